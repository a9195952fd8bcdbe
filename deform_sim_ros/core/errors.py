"""Errors raised by the physics core.

Every error that comes from user input names the field, the value and what is allowed, so that a
node can stop with a one-line message instead of a traceback.
"""


class SceneError(ValueError):
    """A scene (YAML or dict) or one of its values is invalid.

    ``field`` is the dotted path of the offending key (``model.poisson``), ``value`` what was
    given and ``allowed`` a human description of the valid range.
    """

    def __init__(self, field: str, value, allowed: str):
        self.field, self.value, self.allowed = field, value, allowed
        super().__init__(f"{field}: got {value!r}; allowed: {allowed}")


class MeshError(SceneError):
    """A mesh file is missing, empty, non-finite or degenerate."""


class SimulationDiverged(RuntimeError):
    """Stepping stopped because the state became non-finite or unbounded.

    The simulation has been restored to the last good state before this is raised; ``cause``
    names what was detected and ``time`` the simulated time (s) at which it happened.
    """

    def __init__(self, cause: str, time: float):
        self.cause, self.time = cause, time
        super().__init__(f"simulation diverged at t={time:.6f} s: {cause}; state restored to the last good step")
