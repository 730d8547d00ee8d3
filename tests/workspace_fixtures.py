"""Whole-pipeline workspaces for tests, built with the stage functions."""

from __future__ import annotations

from pathlib import Path

PAPER_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "paper.yaml"


def build_workspace(root: Path, config, *, plan: bool = True) -> Path:
    """capture-base → build-graph → index (→ plan-path) of ``config`` into ``root``."""
    import dataclasses

    from vismem.stages import build_graph, capture_base, index, plan_path

    capture_base.run_simulated(config, root)
    config = config.replace("graph", dataclasses.replace(config.graph, jobs=2))
    build_graph.run(config, root)
    index.run(config, root)
    if plan:
        plan_path.run(config, root)
    return root
