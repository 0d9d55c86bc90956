"""Beyond one machine: the opt-in cluster mode (``KOOPNAV_REDIS_URL``, docs/scaling.md).

* :mod:`service.cluster.codec`: dataclass objects (a session) <-> JSON, generically;
* :mod:`service.cluster.sessions`: sessions kept in Redis, any replica steps any of them,
  one compare-and-set per step;
* :mod:`service.cluster.jobs`: fit jobs on an RQ queue in the same Redis (the replica side);
* :mod:`service.cluster.tasks`: what a queue worker runs, and how a worker's death is recorded;
* :mod:`service.cluster.worker`: ``koopnav-worker``, the queue worker (an RQ worker).

redis and rq are the optional extra ``koopnav[cluster]``; they are imported inside these
modules' functions, so the single-machine service never loads them.
"""
