"""Errors for bad input. The CLI prints each as one line and exits with status 2."""


class BtbenchError(Exception):
    """Base class of every error caused by what the user asked for."""


class SpecError(BtbenchError):
    """A malformed BT, task, suite or configuration."""


class PluginError(BtbenchError):
    """An unknown or broken method / task plugin."""


class ParameterError(BtbenchError):
    """A method parameter of the wrong name, type or range."""


class RegionOrderError(BtbenchError):
    """Optimal trajectories cross from a higher to a lower region (Lemma 3 does not apply)."""
