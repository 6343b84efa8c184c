"""Exceptions of rcq. Each message names the parameter and what is allowed."""


class RcqError(Exception):
    """Base class of every error rcq raises on purpose."""


class OptionError(RcqError, ValueError):
    """An option (XML property, Python argument, CLI flag) has a bad value."""


class SceneError(RcqError, ValueError):
    """The scene lacks what the ray caster needs, or holds bad data."""


class BackendError(RcqError, RuntimeError):
    """No usable Dr.Jit backend (libLLVM, CUDA) for the requested variant."""
