"""The console commands of bagtrain: ``bag-train-mv``, ``bag-train-cn``, ``bag-generate``, ``bag-dress``,
``bag-assemble`` (``[project.scripts]`` in pyproject.toml). bagdata's are in :mod:`bagdata.cli`."""
