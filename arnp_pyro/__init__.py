"""arnp-pyro: probabilistic lane-change trajectory prediction with the Attentive Recurrent
Neural Process (ARNP, Zhu et al. 2020) written as Pyro model/guide pairs.

Shape convention (used in every shape comment of the package):

    S  samples (of z, or of predictions)
    B  tasks in a batch (one task = one scenario at one forecast time t0)
    N  points (frames) of a task; Nc context points, Nt target points
    L  frames in one input window (the last L frames before a point, eq. 1)
    F  features per frame
    H  encoding width of the recurrent window encoder (h_t)
    d  output dimensions: (lateral, longitudinal) ego offset from its position at t0, metres

Coordinates: ``x`` is lateral and grows to the right (NGSIM ``Local_X``: lane 1 is the leftmost),
``y`` is longitudinal and grows in the direction of travel; both are the vehicle's front centre,
in metres. A left lane change therefore has a decreasing ``x``.

Data are agent tracks (:mod:`arnp_pyro.data.schema`, version 2); the roles of the surrounding
vehicles are computed by the task builder from what is known at the forecast time t0
(:mod:`arnp_pyro.data.tasks`), so that no input depends on what happens after t0.
"""

__version__ = "0.1.0"

__all__ = ["__version__", "load_run"]


def __getattr__(name):
    # the forecasting API at the top (``arnp_pyro.load_run``), imported when first used: the
    # package's lower layers (data, nn) must import without the models and inference above them
    if name == "load_run":
        from arnp_pyro.inference.forecast import load_run

        return load_run
    raise AttributeError(f"module 'arnp_pyro' has no attribute {name!r}")
