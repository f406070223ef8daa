"""Exceptions raised by sb3_flatland.

Every error names the offending value so that a CLI can print it as one line.
All derive from :class:`Sb3FlatlandError` so callers can catch the family at once.
"""


class Sb3FlatlandError(Exception):
    """Base class of all sb3_flatland errors."""


class UnknownNameError(Sb3FlatlandError, KeyError):
    """A level, controller, speed profile or other registry name does not exist."""

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return str(self.args[0]) if self.args else ""


class InvalidLevelError(Sb3FlatlandError, ValueError):
    """Level parameters that Flatland cannot build (e.g. cities that do not fit the map)."""


class InvalidSeedError(Sb3FlatlandError, ValueError):
    """A seed that is not a non-negative integer."""


class InvalidActionError(Sb3FlatlandError, ValueError):
    """An action outside the action space, masked out, or given to a train that is not pending."""


class EpisodeFinishedError(Sb3FlatlandError, RuntimeError):
    """The episode is over; reset or build a new simulator before stepping again."""


class ResultsFileError(Sb3FlatlandError, ValueError):
    """An existing results file that this version cannot append to."""


class PartnerModelError(Sb3FlatlandError, ValueError):
    """A saved model that is missing, not an SB3 model, or trained on another view."""


class InvalidNetConfigError(Sb3FlatlandError, ValueError):
    """A network hyperparameter or observation space that a feature extractor cannot be built from."""


class PerturbationError(Sb3FlatlandError, ValueError):
    """Settings of a perturbed controller (``perturbed(...)``) that cannot be used."""
