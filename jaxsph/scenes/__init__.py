"""Scenes: each module gives a typed config dataclass and ``build(config) -> Setup``."""
