"""``spikingsim diagnose-validate``: the withheld-effect study of the diagnosis (:mod:`spikingsim.diagnosis.validate`)."""
from __future__ import annotations

import argparse

from spikingsim.diagnosis import validate


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Arguments of ``spikingsim diagnose-validate --out DIR [--quick]``."""
    return validate.add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    """Entry point of ``spikingsim diagnose-validate``; returns 0 on success."""
    return validate.main(args)
