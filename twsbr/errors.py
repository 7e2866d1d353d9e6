"""The project's exception hierarchy.

Every error the tool raises on purpose derives from :class:`TwsbrError`, so a
command-line front end can print it as one line and exit non-zero (2: bad input),
while library users can catch the precise kind.  :class:`CheckFailed` and its
subclasses are verdicts, not input errors: a check the tool makes failed (exit 1).
"""


class TwsbrError(Exception):
    """Base class of every error raised on purpose by twsbr."""


class CheckFailed(TwsbrError):
    """A verdict: something the tool checked does not hold (a controller that fails at T)."""


class RobotFileError(TwsbrError, ValueError):
    """A robot file is missing, malformed, or physically impossible."""


class SynthesisError(TwsbrError):
    """An LMI is infeasible or a design step cannot produce a controller."""


class VerificationError(CheckFailed):
    """A controller fails its check at the sample period T."""


class GainsFileError(TwsbrError, ValueError):
    """A gains.json file does not follow the documented schema."""


class QuantisationError(TwsbrError, ValueError):
    """A gain or signal cannot be represented in the fixed-point design."""


class SelectionError(TwsbrError, ValueError):
    """A requested controller is not in gains.json, is of the wrong kind, or fails at T."""


class UsageError(TwsbrError, ValueError):
    """A command or function is asked for what it does not offer (an unknown output form, contradictory options)."""


class ScoringError(TwsbrError, ValueError):
    """A score is asked for under a rule the metrics do not define."""
