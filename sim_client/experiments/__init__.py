"""The paper's experiments, each one module driven by one ``koopnav-sim`` subcommand: the
prediction benchmark (:mod:`.predict`, Table I / Fig. 4 / Fig. 5, rendered by
:mod:`.predict_report`), the navigation benchmark (:mod:`.bench_nav`, Table II), path tracking
(:mod:`.tracking`, Fig. 6) and the end-to-end demo (:mod:`.demo`). Experiments do not import
each other (only :mod:`.predict` renders through its own :mod:`.predict_report`); what they
share lives in :mod:`.common` (model catalogue, dataset, fitting, episode files),
:mod:`.paper` (the paper's numbers), :mod:`.plots` and :mod:`.rollouts`.
"""
