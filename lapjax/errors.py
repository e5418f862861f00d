"""Errors raised at the API/CLI boundary (never inside jit)."""


class InputError(ValueError):
    """A user-supplied value is out of its allowed range; the message names it."""


class LostProcess(RuntimeError):
    """Another process of a multi-process run was lost (killed, crashed, preempted): a
    collective with it failed.  The CLI exits with ``exit_code`` (75, EX_TEMPFAIL:
    rerun the same command on every process to resume from the last checkpoint)."""

    exit_code = 75
