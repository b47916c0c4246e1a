"""Studies as library objects: a declared config (:mod:`.config`), one runner of its stages
(:mod:`.runner`) and its tables (:mod:`.tables`); ``bagbc study`` is the command (:mod:`.cli`)."""

from bagbc.experiments.config import StudyConfig, load_study  # noqa: F401
