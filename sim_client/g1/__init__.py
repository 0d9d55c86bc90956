"""The simulated Unitree G1 (paper section V-A): its constants (:mod:`.constants`), the assets
that describe it and how they are found and verified (:mod:`.assets`), its pretrained policy
batched over many robots (:mod:`.policy`), the MuJoCo simulator of N robots at once
(:mod:`.sim`) and the physical walls and footprint of a scenario's scene (:mod:`.world`).
mujoco and torch are optional packages imported only where they are used, so importing this
package needs neither.
"""
