"""Sim-to-real gap diagnosis: where simulated and real spikes differ, which unmodelled sensor
effect explains it, its fitted parameters, and how far the held-out gap shrinks.

    >>> from spikingsim.diagnosis import diagnose
    >>> result = diagnose(spikes, "spikingsim", image=lum)      # doctest: +SKIP
    >>> result["effects"][0]["name"], result["gap_before"], result["gap_after"]   # doctest: +SKIP

Modules: ``statistics`` (the localising statistics and their noise floors), ``fit`` (calibration,
fitting, ranking, selection), ``report`` (Markdown + plots), ``validate`` (withheld-effect study),
``cli`` (the ``spikingsim diagnose`` / ``diagnose-validate`` subcommands).
"""
from spikingsim.diagnosis.fit import diagnose  # noqa: F401

__all__ = ["diagnose"]
