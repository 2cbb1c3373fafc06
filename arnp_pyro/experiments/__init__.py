"""The jobs: compositions of named steps over the library (:mod:`arnp_pyro.inference`).

=====================  ==================================================================
``train``              one registered model trained into a run folder (``arnp train``)
``reproduce``          the main job: every model trained and compared (``arnp reproduce``)
``study``              equal Optuna tuning, seeds with intervals, ARNP ablations
``cross_site``         train on one site, test on another (``arnp cross-site``)
``sim2real``           trained on the simulator, tested and adapted on real data
``learning_curve``     each model against the size of its training set
``gp_bench``           the NP family's 1-D GP regression benchmark
=====================  ==================================================================

Shared pieces (settings, data, task sets, train-or-reuse, JSON) live in :mod:`.common`; no job
imports another job's private names. The one-off research scripts live outside the package,
in the repository's ``studies/`` folder.
"""
