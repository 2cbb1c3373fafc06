"""Task builders that break the cut between history and future on purpose: the mutants that the
readers' counterfactual tests must catch (``tests/test_highd.py``, ``tests/test_interaction.py``).
"""

from arnp_pyro.data import TaskSet


class LateInputs(TaskSet):
    """A mutant: the ego's state at t0 read from the frame 1 s later."""

    def batch(self, pairs, with_targets=True, **kw):
        return super().batch([(m, min(k + 10, int(self.tensors.length[m]) - 1))
                              for m, k in pairs], with_targets, **kw)  # fmt: skip
