"""The shared options of vismem/cli/common.py: declared once, taken by every command."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import pytest
import typer
from typer.testing import CliRunner

from vismem.cli.common import Common, stage_command
from vismem.cli.main import COMMANDS, app

runner = CliRunner()
EVERY = ("--workspace", "--overwrite", "--json", "--verbose", "--quiet", "--debug")


@pytest.mark.parametrize("name", [name for name, _ in COMMANDS])
def test_every_command_lists_the_shared_options(name):
    res = runner.invoke(app, [name, "--help"])
    assert res.exit_code == 0, res.output
    for opt in EVERY:
        assert opt in res.output, (name, opt)
    assert ("--config" in res.output) == (name != "report")
    images = name in ("capture-base", "build-graph")
    assert ("--images" in res.output) == images and ("--skip-bad" in res.output) == images
    assert ("--intrinsics" in res.output) == (images or name == "plan-path")


def _toy_app(fn) -> typer.Typer:
    toy = typer.Typer()
    toy.command()(fn)
    toy.command("other")(lambda: None)  # two commands, so the toy's is named
    return toy


def test_values_reach_the_command_and_its_summary_is_printed(tmp_path):
    seen = {}

    @stage_command(takes=("config", "fov_deg"), result_key="out")
    def toy(
        common: Common,
        name: Annotated[str, typer.Argument()],
        count: Annotated[int, typer.Option("--count")] = 1,
    ) -> dict:
        seen.update(common=common, name=name, count=count)
        return {"stage": "toy", "out": str(common.workspace / name)}

    cfg = tmp_path / "c.yaml"
    cfg.write_text("{}")
    args = ["toy", "bob", "-w", str(tmp_path), "-c", str(cfg), "--fov-deg", "70", "--count", "3"]
    res = runner.invoke(_toy_app(toy), [*args, "--overwrite", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == {"stage": "toy", "out": str(tmp_path / "bob")}
    assert seen["name"] == "bob" and seen["count"] == 3
    assert seen["common"] == Common(
        workspace=tmp_path, config=cfg, fov_deg=70.0, overwrite=True, json_out=True
    )
    # an option the command did not take is not on its command line
    res = runner.invoke(_toy_app(toy), [*args, "--skip-bad"])
    assert res.exit_code == 2 and "--skip-bad" in res.output
    # without --json the result's path alone is on stdout
    res = runner.invoke(_toy_app(toy), args)
    assert res.exit_code == 0 and res.stdout.strip() == str(tmp_path / "bob")


def test_a_command_cannot_redeclare_a_shared_option():
    def toy(common: Common, workspace: Annotated[Path, typer.Option("--ws")]) -> dict:
        return {}

    with pytest.raises(ValueError, match="redeclares shared options"):
        stage_command()(toy)
    with pytest.raises(ValueError, match="not shared options"):
        stage_command(takes=("colour",))
