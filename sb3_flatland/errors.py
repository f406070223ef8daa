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


class StudentModelError(Sb3FlatlandError, ValueError):
    """A plan-reading student's model (:mod:`sb3_flatland.nets.student`) that cannot answer a layer: a file that is
    not one, a model of the other layer or of other inputs, or inputs it names that do not exist."""


class PlanLayoutError(Sb3FlatlandError, ValueError):
    """The MAPF ``plan`` layout without a planner beside the router to read, or a routing model whose observation
    space and recorded layout disagree."""


class InvalidNetConfigError(Sb3FlatlandError, ValueError):
    """A network hyperparameter or observation space that a feature extractor cannot be built from."""


class PerturbationError(Sb3FlatlandError, ValueError):
    """Settings of a perturbed controller (``perturbed(...)``) that cannot be used."""


class TakeoverError(Sb3FlatlandError, ValueError):
    """A take-over that cannot run: a fraction outside (0, 1), or a controller that cannot hand over or take over a
    live decision-level simulator mid-episode."""


class FlatlandPolicyError(Sb3FlatlandError, RuntimeError):
    """A controller run as a Flatland policy (:mod:`sb3_flatland.controllers.flatland_policy`) asked about an env it
    cannot follow: no env in its observations, an env stepped without asking it, or an env whose trains are not where
    the policy's simulator has them."""


class LevelFileError(Sb3FlatlandError, ValueError):
    """A level file (``--level PATH``) that is missing, unreadable, or not an env saved by Flatland's
    ``RailEnvPersister``."""
