"""The prediction benchmark's report: ``report.json``, ``report.md``, ``rollout.png``,
``constant_command.png`` (paper Table I, Fig. 4, Fig. 5).

Rendered only from the report dict that :func:`sim_client.experiments.predict.run_bench`
builds (also saved as ``report.json``), so a report can be re-rendered without the server:
:func:`write_report`. The paper's numbers come from :mod:`sim_client.experiments.paper`.
matplotlib (optional) is imported where a figure is drawn, with the Agg backend.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim_client.experiments import paper
from sim_client.experiments.paper import KOOPMAN as PAPER_KOOPMAN
from sim_client.experiments.paper import table_i

STRUCTURED = "SE2-Koopman-PA (Poly3+Cross+Trig)"

COLUMNS: tuple[tuple[str, str], ...] = (
    ("rmse_phys", "RMSE phys"),
    ("train_time_s", "Train time (s)"),
    ("lift_dim", "Lift dim"),
    ("rmse_pos", "RMSE pos (m)"),
    ("rmse_vel", "RMSE vel (m/s)"),
    ("rmse_px", "X (m)"),
    ("rmse_py", "Y (m)"),
    ("rmse_yaw", "Yaw (rad)"),
    ("rmse_vx", "Vx (m/s)"),
    ("rmse_vy", "Vy (m/s)"),
    ("rmse_wz", "Yaw rate (rad/s)"),
)
BASELINE_KINDS = ("linear", "component_linear", "mlp", "integrator")
assert tuple(k for k, _ in COLUMNS) == paper.TABLE_I_COLUMNS


def _fmt(v: Any, key: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if key == "lift_dim":
        return str(int(v))
    if key == "train_time_s":
        return f"{v:.3f}" if v < 10 else f"{v:.1f}"
    return f"{v:.4f}"


def table_groups(board: list[dict[str, Any]]) -> list[tuple[str, list[dict[str, Any]]]]:
    """Table I's groups from the leaderboard (already sorted by RMSE_phys).

    Koopman PA top 3, Koopman NP top 3 (plus the paper's chosen model when it is not among
    them, so its row is always there), SE(2) models top 3, and every baseline.
    """
    rows = sorted(board, key=lambda r: r["rmse_phys"])
    pa = [r for r in rows if r["kind"] == "koopman" and r["phase"]]
    np_ = [r for r in rows if r["kind"] == "koopman" and not r["phase"]]
    top_pa = pa[:3]
    chosen = [r for r in pa[3:] if r["model"] == PAPER_KOOPMAN]
    for r in chosen:
        rank = pa.index(r) + 1
        top_pa = [*top_pa, {**r, "model": f"{r['model']} (paper's choice; rank {rank})"}]
    groups = [
        ("Koopman, phase augmented (top 3 by RMSE phys)", top_pa),
        ("Koopman, no phase (top 3)", np_[:3]),
        ("SE(2)-structured Koopman (top 3)", [r for r in rows if r["kind"] == "se2_koopman"][:3]),
        ("Baselines", [r for r in rows if r["kind"] in BASELINE_KINDS]),
    ]
    return [(g, rs) for g, rs in groups if rs]


def one_step_table(board: list[dict[str, Any]]) -> str:
    """Markdown of the one-step table; a *paper* row under each row Table I has."""
    head = ["Model", *[c[1] for c in COLUMNS], "12-step RMSE pos (m)"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for group, rows in table_groups(board):
        out.append(f"| **{group}** |" + " |" * (len(head) - 1))
        for r in rows:
            cells = [_fmt(r.get(k), k) for k, _ in COLUMNS]
            out.append(f"| {r['model']} | " + " | ".join(cells)
                       + f" | {_fmt(r.get('rollout_rmse_pos_final'))} |")
            base = r["model"].split(" (paper's choice")[0]
            if base in paper.TABLE_I:
                p = paper.TABLE_I[base]
                cells = [_fmt(v, k) for v, (k, _) in zip(p, COLUMNS, strict=True)]
                out.append("| &nbsp;&nbsp;*paper* | " + " | ".join(f"*{c}*" for c in cells)
                           + f" | *{_fmt(paper.TWELVE_STEP_POS.get(base))}* |")
    return "\n".join(out)


def _final(curves: dict[str, Any], label: str, key: str = "rollout_rmse_pos") -> float | None:
    c = curves.get(label) or {}
    v = c.get(key)
    return float(v[-1]) if v else None


def check_bar(report: dict[str, Any]) -> dict[str, Any]:
    """The bar for the structured model on the held-out windows, at the last step: RMSE_pos
    <= the paper's Koopman figure (0.188 m), <= half of Linear-PA's, < the Integrator's."""
    curves = report["curves"]
    bar = paper.TWELVE_STEP_POS[PAPER_KOOPMAN]
    s = report.get("structured")
    se2, lin = _final(curves, s) if s else None, _final(curves, "Linear-PA")
    integ = _final(curves, "Integrator")
    checks = []
    if se2 is not None:
        checks.append({"check": f"<= {bar:.3f} m (paper's Koopman-PA)", "value": se2,
                       "limit": bar, "pass": se2 <= bar})
        if lin is not None:
            checks.append({"check": "<= 0.5 x Linear-PA", "value": se2, "limit": 0.5 * lin,
                           "pass": se2 <= 0.5 * lin})
        if integ is not None:
            checks.append({"check": "< Integrator", "value": se2, "limit": integ,
                           "pass": se2 < integ})
    return {"model": s, "checks": checks,
            "pass": bool(checks) and all(c["pass"] for c in checks)}


def _short(label: str) -> str:
    return label.replace(" (Poly3+Cross+Trig)", "")


def plot_rollout(report: dict[str, Any], path: Path) -> None:
    """Fig. 4: 12-step RMSE_phys and RMSE_pos, mean and +-1 std band, log y axis (the
    paper's dictionary drifts an order of magnitude past the others)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9.5, 3.8), dpi=90)
    for ax, key, title in ((axes[0], "rollout_rmse_phys", "RMSE$_{phys}$"),
                           (axes[1], "rollout_rmse_pos", "RMSE$_{pos}$ (m)")):
        for label in report["plotted"]:
            c = report["curves"].get(label) or {}
            mean, std = c.get(key), c.get(key + "_std")
            if not mean:
                continue
            k = list(range(1, len(mean) + 1))
            (line,) = ax.plot(k, mean, marker="o", ms=3, label=_short(label))
            if std:
                lo = [max(m - s, m * 0.05) for m, s in zip(mean, std, strict=True)]
                hi = [m + s for m, s in zip(mean, std, strict=True)]
                ax.fill_between(k, lo, hi, color=line.get_color(), alpha=0.15)
        ax.set_yscale("log")
        ax.set_xlabel(f"rollout step (dt = {report['sweep']['request'].get('dt', 0.5)} s)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axes[1].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_constant(report: dict[str, Any], path: Path) -> None:
    """Fig. 5: the held-out constant-command trajectory and every model's rollout, x-y plane.
    Axes are fitted to the truth (with margin) so a diverging model leaves the frame instead
    of shrinking the truth to a dot; its error is in the legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cc = report["constant_command"]
    tr = cc["truth"]
    fig, ax = plt.subplots(figsize=(6.0, 5.2), dpi=90)
    s = cc["stride"]
    n = cc["steps"] * s + 1  # the truth over the rollout's horizon only
    ax.plot(tr["px"][:n], tr["py"][:n], color="k", lw=2, label="ground truth (MuJoCo)")
    ax.plot(tr["px"][: cc["steps"] * s + 1 : s], tr["py"][: cc["steps"] * s + 1 : s], "ko", ms=3)
    for label, m in cc["models"].items():
        ax.plot(m["px"], m["py"], marker="o", ms=3, lw=1.2,
                label=f"{_short(label)} (end err {m['pos_error'][-1]:.2f} m)")
    xs, ys = tr["px"][:n], tr["py"][:n]
    span = max(max(xs) - min(xs), max(ys) - min(ys), 0.5)
    cx, cy = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2
    ax.set_xlim(cx - 0.8 * span, cx + 0.8 * span)
    ax.set_ylim(cy - 0.8 * span, cy + 0.8 * span)
    ax.set_aspect("equal")
    c = cc["command"]
    ax.set_title(f"constant command vx={c['vx']}, vy={c['vy']}, wz={c['wz']}; "
                 f"{cc['steps']} steps", fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _shared(report: dict[str, Any]) -> str:
    """The shared accumulation seconds per family, e.g. ``koopman 111.7 s, se2_koopman 20.4 s``."""
    seen: dict[str, float] = {}
    kinds = {r["model"]: r["kind"] for r in report["leaderboard"]}
    for label, c in report["curves"].items():
        sec = (c.get("dataset") or {}).get("shared_accumulation_seconds")
        if sec:
            fam = "se2_koopman" if kinds.get(label) == "se2_koopman" else "koopman/linear"
            seen.setdefault(fam, float(sec))
    return ", ".join(f"{k} {v:.1f} s" for k, v in seen.items()) or "none"


def _ratio(a: float | None, b: float | None) -> str:
    return "-" if a is None or b in (None, 0) else f"{a / b:.2f}x"


def _clip_note(curves: dict[str, Any], label: str, other: str) -> str:
    """Why a clipped Koopman model can lose one step ahead: how much clipping moved its A."""
    c, o = (curves.get(label) or {}).get("clipping"), (curves.get(other) or {}).get("clipping")
    if not c or not c.get("clipped"):
        return ""
    txt = (f" Spectral clipping (which the paper applies) moved {c['clipped']} eigenvalues of its"
           f" A (spectral radius {c['spectral_radius_before']:.3f} before) and changed A by "
           f"{c['frobenius_change']:.2f} in Frobenius norm")
    if o and o.get("frobenius_change") is not None:
        txt += (f", against {o.get('clipped')} eigenvalues and {o['frobenius_change']:.2f} for "
                f"{other}")
    return txt + "; the clipped A no longer is the least-squares fit."


@dataclass(frozen=True)
class _Facts:
    """What the findings compare: leaderboard rows and 12-step errors of the paper's models."""

    report: dict[str, Any]
    board: dict[str, dict[str, Any]]
    curves: dict[str, Any]
    kp: dict[str, Any] | None
    lin: dict[str, Any] | None
    integ: dict[str, Any] | None
    mlp: dict[str, Any] | None
    kp12: float | None
    lin12: float | None
    int12: float | None
    mlp12: float | None

    @classmethod
    def of(cls, report: dict[str, Any]) -> _Facts:
        board = {r["model"]: r for r in report["leaderboard"]}
        curves = report["curves"]
        return cls(report, board, curves, board.get(PAPER_KOOPMAN), board.get("Linear-PA"),
                   board.get("Integrator"), board.get("MLP-PA"),
                   _final(curves, PAPER_KOOPMAN), _final(curves, "Linear-PA"),
                   _final(curves, "Integrator"), _final(curves, "MLP-PA"))


def _best_one_step(f: _Facts) -> str | None:
    board = f.report["leaderboard"]
    best = min(board, key=lambda r: r["rmse_phys"])
    paper_best = [r for r in board if r["kind"] != "se2_koopman"]
    pb = min(paper_best, key=lambda r: r["rmse_phys"]) if paper_best else None
    kp = f.kp
    return (
        f"**Best one-step model.** Paper: {PAPER_KOOPMAN} (RMSE phys "
        f"{table_i(PAPER_KOOPMAN, 'rmse_phys'):.4f}). Here: "
        f"{best['model']} ({best['rmse_phys']:.4f}); among the paper's models "
        + (f"{pb['model']} ({pb['rmse_phys']:.4f})" if pb else "-")
        + (f", and {PAPER_KOOPMAN} has {kp['rmse_phys']:.4f} (rank "
           f"{[r['model'] for r in paper_best].index(PAPER_KOOPMAN) + 1} of {len(paper_best)})"
           if kp else "") + "."
    )


def _one_step_koopman_vs_linear(f: _Facts) -> str | None:
    kp, lin = f.kp, f.lin
    if not (kp and lin):
        return None
    red = 1 - kp["rmse_pos"] / lin["rmse_pos"]
    paper_red = 1 - table_i(PAPER_KOOPMAN, "rmse_pos") / table_i("Linear-PA", "rmse_pos")
    phys_better = kp["rmse_phys"] < lin["rmse_phys"]
    return (
        f"**One-step Koopman-PA vs Linear-PA.** Paper: RMSE phys "
        f"{table_i(PAPER_KOOPMAN, 'rmse_phys'):.4f} vs {table_i('Linear-PA', 'rmse_phys'):.4f} "
        f"and a {100 * paper_red:.0f} % lower position error. Here: {kp['rmse_phys']:.4f} vs "
        f"{lin['rmse_phys']:.4f} ({'Koopman better' if phys_better else 'Linear better'}), "
        f"position error {abs(100 * red):.0f} % {'lower' if red >= 0 else 'higher'} for "
        "Koopman-PA."
        + ("" if phys_better else _clip_note(f.curves, PAPER_KOOPMAN, "Linear-PA"))
    )


def _twelve_step_koopman_vs_linear(f: _Facts) -> str | None:
    kp12, lin12, int12 = f.kp12, f.lin12, f.int12
    if kp12 is None or lin12 is None:
        return None
    beats = [lbl for lbl in ("Integrator",) if int12 is not None and kp12 > int12]
    p_kp, p_lin = paper.TWELVE_STEP_POS[PAPER_KOOPMAN], paper.TWELVE_STEP_POS["Linear-PA"]
    return (
        f"**12-step Koopman-PA vs Linear-PA (the main difference).** Paper: {p_kp:.3f} vs "
        f"{p_lin:.3f} m ({_ratio(p_kp, p_lin)}). Here: {kp12:.3f} vs {lin12:.3f} m "
        f"({_ratio(kp12, lin12)})"
        + (f"; the Integrator, which needs no data, reaches {int12:.3f} m"
           if int12 is not None else "")
        + (" and beats both" if beats and lin12 > (int12 or 0) else "") + ". "
        "The paper's dictionary (powers, pairwise products, sin/cos of single entries) has "
        "no cos(yaw)·v or sin(yaw)·v observables, so no linear map of its lifted state can "
        "rotate the body-frame velocity by the heading into the window frame "
        "(docs/models.md). Position predictions are right while the heading is still near "
        "the window's 0 and drift as the robot turns; 6 s of our command schedules (|wz| up "
        "to 0.8 rad/s, redrawn every 0.5 s) turn it a lot. Linear-PA has the same "
        f"limitation. Why the paper saw {p_kp:.3f} m we cannot check from its text (how much "
        "its validation rollouts turn, or how it expresses the pose, is not stated)."
    )


def _integrator(f: _Facts) -> str | None:
    integ, int12 = f.integ, f.int12
    if not integ:
        return None
    worse = [lbl for lbl, c in f.curves.items()
             if lbl.startswith(("Koopman", "Linear", "Component")) and c.get("rollout_rmse_pos")
             and int12 is not None and c["rollout_rmse_pos"][-1] < int12]
    return (
        f"**Integrator.** Paper: worst one-step model (RMSE phys "
        f"{table_i('Integrator', 'rmse_phys'):.4f}). Here: "
        f"{integ['rmse_phys']:.4f} one-step and {int12:.3f} m at 12 steps; "
        + (f"{len(worse)} paper-dictionary/linear models beat it at 12 steps"
           if worse else "no paper-dictionary or linear model beats it at 12 steps")
        + ". The pretrained unitree_rl_gym policy tracks its command closely in MuJoCo "
        "(heading-frame velocities, docs/sim_client.md), so v' = u is a good guess, and the "
        "integrator composes the pose with the heading, which the paper's dictionary cannot."
    )


def _mlp(f: _Facts) -> str | None:
    mlp, mlp12, lin12 = f.mlp, f.mlp12, f.lin12
    if not (mlp and mlp12 is not None):
        return None
    cfg = f.report["config"]
    se12 = _final(f.curves, STRUCTURED)
    return (
        f"**MLP.** Paper: MLP-PA 12-step RMSE pos {paper.TWELVE_STEP_POS['MLP-PA']:.3f} m, "
        f"{table_i('MLP-PA', 'train_time_s'):.0f} s to train. Here: "
        f"{mlp12:.3f} m, {mlp['train_time_s']:.0f} s, trained on at most "
        f"{cfg.get('mlp_samples')} transitions (the sweep's `max_train_samples`) for "
        f"{cfg.get('mlp_epochs') or paper.MLP_EPOCHS} epochs, so it is not the paper's "
        "full-data MLP. "
        + ("It beats Linear-PA at 12 steps: unlike the linear dictionaries it can represent "
           "the rotation by the heading." if lin12 is not None and mlp12 < lin12 else
           "It does not beat Linear-PA at 12 steps, as in the paper.")
        + (f" The structured model reaches {se12:.3f} m." if se12 is not None else "")
    )


def _magnitudes(f: _Facts) -> str | None:
    mags = [(k, f.board[k]["rmse_phys"] / table_i(k, "rmse_phys"))
            for k in paper.TABLE_I if k in f.board]
    if not mags:
        return None
    lo, hi = min(m for _, m in mags), max(m for _, m in mags)
    return (
        f"**Magnitudes.** Our one-step RMSE phys is {lo:.2f}x to {hi:.2f}x Table I's for the "
        "rows both have. Different simulator (MuJoCo, not IsaacGym), a pretrained policy "
        "instead of the authors', velocities in the heading frame, 50 Hz logs with the "
        "command averaged over each model step (docs/dataset.md); the paper's noise sources "
        "and command ranges are not known exactly."
    )


def _divergent(f: _Facts) -> str | None:
    int12 = f.int12
    finals = [(lbl, _final(f.curves, lbl)) for lbl in f.curves if lbl.startswith("Koopman")]
    blown = [(lbl, v) for lbl, v in finals if v is not None and int12 and v > 3 * int12]
    if not blown:
        return None
    blown.sort(key=lambda t: -t[1])
    worst = ", ".join(f"{lbl} {v:.2f} m" for lbl, v in blown[:4])
    return (
        f"**Divergent rollouts.** {len(blown)} paper-dictionary models end the 12 steps more "
        f"than 3x the Integrator's error off (worst: {worst}). Spectral clipping keeps the "
        "eigenvalues of A inside the unit circle (no exponential blow-up), which does not "
        "stop a biased prediction from accumulating."
        + (" The worst are trig dictionaries, plausibly because sin/cos of the pose "
           "entries meet values at rollout time that the window-frame training data rarely "
           "contain (not verified further)."
           if sum("Trig" in lbl for lbl, _ in blown[:4]) >= 3 else "")
    )


def _structured(f: _Facts) -> str | None:
    return (
        "**The SE(2)-structured model** (not in the paper) lifts only the heading-independent "
        "part ([vx, vy, wz] and the phase clock) and composes the pose exactly "
        "(docs/models.md), so what it learns at one heading holds at every heading."
    )


#: the findings in report order; each says nothing (None) when its models are missing
FINDINGS: tuple[Callable[[_Facts], str | None], ...] = (
    _best_one_step, _one_step_koopman_vs_linear, _twelve_step_koopman_vs_linear, _integrator,
    _mlp, _magnitudes, _divergent, _structured,
)


def findings(report: dict[str, Any]) -> list[str]:
    """Each difference from the paper, with our numbers and the reason as far as we know it.

    Every sentence that compares is computed from the numbers, so a run that turns out the
    other way says so instead of repeating the paper.
    """
    facts = _Facts.of(report)
    return [text for finding in FINDINGS if (text := finding(facts)) is not None]


def _md_header(report: dict[str, Any]) -> list[str]:
    ds = report["dataset"]
    col = ds.get("collection") or {}
    req = report["sweep"]["request"]
    return [
        "# Prediction benchmark (paper Table I, Fig. 4, Fig. 5)",
        "",
        f"Dataset: {ds['logs']} logs from `{ds['dir']}`"
        + (f" ({col.get('trajectories')} trajectories, {col.get('logged_s', 0) / 3600:.2f} "
           f"robot-hours logged, {col.get('falls')} falls)" if col else "")
        + f". Sweep `{report['sweep']['job_id']}` on {report['server']}: "
        + ", ".join(f"{k}={json.dumps(v)}" for k, v in req.items())
        + ". Split by trajectory (validation_fraction of the logs held out).",
        "",
        f"Command: `{report['config'].get('command')}`",
        "",
    ]


def _md_bar(bar: dict[str, Any]) -> list[str]:
    lines = ["## Bar for the structured model (12-step RMSE pos on held-out trajectories)", ""]
    if not bar["checks"]:
        return [*lines, "The structured model is not in this sweep: not checked."]
    lines += [f"Model: {bar['model']}. Overall: **{'PASS' if bar['pass'] else 'FAIL'}**.", "",
              "| check | value (m) | limit (m) | result |", "|---|---|---|---|"]
    for c in bar["checks"]:
        lines.append(f"| {c['check']} | {c['value']:.4f} | {c['limit']:.4f} | "
                     f"{'pass' if c['pass'] else 'FAIL'} |")
    return lines


def _md_one_step(report: dict[str, Any]) -> list[str]:
    return [
        "",
        "## One-step prediction error (Table I layout; validation trajectories)",
        "",
        "Rows sorted by RMSE phys within each group; *paper* rows are Table I's numbers "
        "(paper's \"Linear\"/\"MLP\" = our NP variants). Lift dim counts the commands, as "
        "Table I. The last column is our 12-step position error (paper: section VI-B text). "
        "Train time is what the service reports per model: for the closed-form families it "
        "includes the one shared pass that accumulates the sums of the largest dictionary "
        f"({_shared(report)}), after which each grid point is a solve.",
        "",
        one_step_table(report["leaderboard"]),
    ]


def _md_rollouts(report: dict[str, Any]) -> list[str]:
    lines = [
        "",
        "## 12-step rollouts (Fig. 4)",
        "",
        "![rollout](rollout.png)",
        "",
        "Mean over held-out windows, band = +-1 std of the per-window RMS error; log scale.",
        "",
        "| model | RMSE phys @12 | paper | RMSE pos @12 (m) | paper |",
        "|---|---|---|---|---|",
    ]
    curves = report["curves"]
    for label in report["plotted"]:
        c = curves.get(label) or {}
        if not c.get("rollout_rmse_pos"):
            continue
        lines.append(
            f"| {label} | {_fmt(_final(curves, label, 'rollout_rmse_phys'))} | "
            f"{_fmt(paper.TWELVE_STEP_PHYS.get(label))} | {_fmt(_final(curves, label))} | "
            f"{_fmt(paper.TWELVE_STEP_POS.get(label))} |"
        )
    return lines


def _md_constant(report: dict[str, Any]) -> list[str]:
    cc = report["constant_command"]
    cmd = cc["command"]
    lines = [
        "",
        "## Held-out constant-command trajectory (Fig. 5)",
        "",
        f"One fresh trajectory (seed {cmd['seed']}, not a dataset seed): {cmd['settle_s']} s of "
        f"zero command, then vx={cmd['vx']}, vy={cmd['vy']}, wz={cmd['wz']} held for "
        f"{cmd['duration_s']} s. Each model rolled out {cc['steps']} steps from the state at the "
        "command's start via `POST /v1/models/{id}/predict`.",
        "",
        "![constant command](constant_command.png)",
        "",
        "| model | position error after 1 / 4 / 8 / 12 steps (m) |",
        "|---|---|",
    ]
    for label, m in cc["models"].items():
        e = m["pos_error"]
        pick = [e[i] for i in (1, 4, 8, 12) if i < len(e)]
        lines.append(f"| {label} | " + " / ".join(f"{v:.3f}" for v in pick) + " |")
    return lines


def markdown(report: dict[str, Any], bar: dict[str, Any]) -> str:
    """The whole report as markdown (PNG links relative to the report)."""
    lines = [*_md_header(report), *_md_bar(bar), *_md_one_step(report),
             *_md_rollouts(report), *_md_constant(report),
             "", "## Differences from the paper", ""]
    lines += [f"- {f}" for f in findings(report)]
    lines.append("")
    return "\n".join(lines)


def write_report(report: dict[str, Any], out: str | Path) -> dict[str, Any]:
    """Write report.json, report.md, rollout.png and constant_command.png; return the bar."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    bar = check_bar(report)
    report["bar"] = bar
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    plot_rollout(report, out / "rollout.png")
    plot_constant(report, out / "constant_command.png")
    (out / "report.md").write_text(markdown(report, bar))
    return bar
