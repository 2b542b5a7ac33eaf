"""The `vtl run` command line: bad input, config files, a user's own network."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from sim.cli import main
from sim.config import resolve_config
from tests.sim.conftest import CliRun, cli_run


def error_of(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """Run the CLI expecting a usage error; the one line it printed on stderr."""
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, f"{argv}: exit {code}, stderr {err!r}"
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("vtl: error:"), err
    return lines[0]


@pytest.mark.parametrize(("args", "mentions"), [
    (["--loss", "1.5"], ["channel.loss", "1.5"]),
    (["--set", "foo.bar=1"], ["foo"]),
    (["--set", "channel.frames.Nope.loss=1"], ["Nope"]),
    (["--set", "channel.frames.EvRequest.los=1"], ["'channel.frames.EvRequest.los'"]),
    (["--set", "channel.frames.EvRequest.loss=2"], ["channel.frames.EvRequest.loss must"]),
    (["--set", 'channel.frames.EvRequest.loss="x"'], ["channel.frames.EvRequest.loss: Expected"]),
    (["--junction", "J1"], ["--net FILE with --junction"]),
    (["--net", "/missing.net.xml", "--junction", "C"], ["/missing.net.xml"]),
    (["--profile", "nope"], ["nope", "smoke"]),
    (["--controller", "nope"], ["nope", "fixed"]),
    (["--config", "missing.toml"], ["missing.toml"]),
    (["--set", "drain_s"], ["drain_s"]),
    (["--seed", "-1"], ["seed"]),
])
def test_bad_input_is_one_line_error(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                     args: list[str], mentions: list[str]) -> None:
    line = error_of(capsys, ["run", "--profile", "smoke", "-q", "--out", str(tmp_path), *args])
    for word in mentions:
        assert word in line, line
    assert not list(tmp_path.rglob("run.mcap"))


def test_invalid_toml_is_one_line_error(capsys: pytest.CaptureFixture[str],
                                        tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("seed = = 3\n")
    line = error_of(capsys, ["run", "--config", str(bad), "-q", "--out", str(tmp_path)])
    assert "bad.toml" in line


def test_unknown_key_in_toml_is_named(capsys: pytest.CaptureFixture[str],
                                      tmp_path: Path) -> None:
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('profile = "smoke"\n[channel]\nlos = 0.5\n')
    line = error_of(capsys, ["run", "--config", str(cfg), "-q", "--out", str(tmp_path)])
    assert "channel.los" in line


@pytest.mark.slow
def test_toml_config_sets_values(tmp_path: Path) -> None:
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('seed = 3\nprofile = "smoke"\ndrain_s = 0\n\n[channel]\nlatency_ms = 5.0\n')
    out = tmp_path / "out"
    code = main(["run", "--config", str(cfg), "--out", str(out), "-q"])
    assert code == 0
    (run_dir,) = out.iterdir()
    assert run_dir.name.startswith("fixed-smoke-s3-")
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["seed"] == 3
    assert s["radio"]["mean_latency_ms"] == pytest.approx(5.0)


@pytest.mark.slow
def test_set_overrides_the_config_file(tmp_path: Path) -> None:
    """--set comes after --config, and the short forms after --set: the last one wins."""
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('seed = 3\nprofile = "smoke"\n')
    run = cli_run(tmp_path / "out", "--config", str(cfg), "--set", "seed=4",
                  "--set", "channel.latency_ms=7", "--latency-ms", "3")
    assert run.summary["seed"] == 4
    assert run.summary["radio"]["mean_latency_ms"] == pytest.approx(3.0)


# -- a user's own network ----------------------------------------------------------------

@pytest.mark.slow
def test_users_network_and_routes(reference: CliRun,
                                  smoke_run: Callable[..., CliRun]) -> None:
    (net,) = reference.run_dir.glob("*.net.xml")
    (routes,) = reference.run_dir.glob("*.rou.xml")
    mine = smoke_run("--seed", "1", "--net", str(net), "--routes", str(routes),
                     "--junction", "C")
    assert mine.summary["departed"] == reference.summary["departed"]
    assert mine.summary["collisions"] == 0
    assert mine.summary["frames_sent"] > 0
    assert mine.run_dir.name != reference.run_dir.name  # the network is part of the config


@pytest.mark.slow
def test_users_network_with_unknown_junction_lists_the_ids(
        capsys: pytest.CaptureFixture[str], reference: CliRun, tmp_path: Path) -> None:
    (net,) = reference.run_dir.glob("*.net.xml")
    line = error_of(capsys, ["run", "--profile", "smoke", "-q", "--out", str(tmp_path),
                             "--net", str(net), "--junction", "XYZ"])
    assert "XYZ" in line
    assert "C" in line.split("XYZ", 1)[1]  # the ids to choose from come after the bad one


def test_routes_without_net_is_an_error(capsys: pytest.CaptureFixture[str],
                                        tmp_path: Path) -> None:
    routes = tmp_path / "x.rou.xml"
    routes.write_text("<routes/>\n")
    line = error_of(capsys, ["run", "--routes", str(routes), "-q", "--out", str(tmp_path)])
    assert "--net" in line


def test_net_without_junction_is_an_error(capsys: pytest.CaptureFixture[str],
                                          tmp_path: Path) -> None:
    net = tmp_path / "x.net.xml"
    net.write_text("<net/>\n")
    line = error_of(capsys, ["run", "--net", str(net), "-q", "--out", str(tmp_path)])
    assert "--junction" in line


def test_progress_estimates_the_time_left_from_the_recent_pace(
        capsys: pytest.CaptureFixture[str]) -> None:
    from sim.cli.commands import _Progress
    from sim.pipeline.run import ProgressInfo

    progress = _Progress()
    progress.tty = False  # a line every 10 s of wall time
    # 40x real time for the first 20 s of wall, then 10x as the network fills.
    for wall in range(0, 31):
        t = 40.0 * min(wall, 20) + 10.0 * max(0, wall - 20)
        progress(ProgressInfo(t_s=t, end_s=1200.0, vehicles=100, wall_s=float(wall)))
    last = capsys.readouterr().err.strip().splitlines()[-1]
    # At 30 s: 900 s simulated, 300 s to go at the last 10 s' pace of 10x: 30 s, not the
    # 10 s that the mean pace (30x) would say.
    assert "~  30 s left at this pace" in last, last


@pytest.mark.parametrize("command", ["run", "sweep", "report"])
def test_an_output_directory_that_cannot_be_used_is_one_line(
        capsys: pytest.CaptureFixture[str], tmp_path: Path, command: str) -> None:
    a_file = tmp_path / "afile"
    a_file.write_text("")
    sweep = tmp_path / "s.toml"
    sweep.write_text('name = "s"\n[base]\nprofile = "smoke"\n[grid]\nseed = [1]\n')
    first = {"run": ["run", "--profile", "smoke", "-q"], "sweep": ["sweep", str(sweep), "-q"],
             "report": ["report", str(tmp_path)]}[command]
    line = error_of(capsys, [*first, "--out", str(a_file)])
    assert line == f"vtl: error: --out {a_file} is a file, not a directory: give a directory"
    line = error_of(capsys, [*first, "--out", str(a_file / "under")])
    assert line.startswith(f"vtl: error: --out {a_file / 'under'} cannot be made (")
    assert not list(tmp_path.glob("runs*"))  # nothing was run


def test_vtl_config_takes_the_short_forms_of_vtl_run(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "--controller", "vtl-ev", "--seed", "3", "--loss", "0.2",
                 "--set", "itc.zone_radius_m=150"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert (cfg["controller"], cfg["seed"], cfg["channel"]["loss"]) == ("vtl-ev", 3, 0.2)
    assert cfg["itc"]["zone_radius_m"] == 150


def test_the_run_table_says_how_many_never_entered_only_of_a_whole_run() -> None:
    from sim.cli.commands import summary_table

    base = {"controller": "fixed", "seed": 1, "sim_time_s": 50.0, "wall_s": 1.0, "rtf": 50.0,
            "unfinished": 3, "segments": [], "waiting_to_enter_at_end": 4}
    assert "4 never entered" in summary_table({**base, "complete": True}).splitlines()[0]
    assert "never entered" not in summary_table({**base, "complete": False}).splitlines()[0]


def test_the_settings_line_names_every_setting_that_is_not_the_default() -> None:
    from sim.cli.commands import settings_line

    cfg = resolve_config(sets=["channel.loss=0.2", "itc.fixed.green_s=20", "seed=3"])
    line = settings_line(cfg.to_dict())
    assert line.startswith("controller fixed, profile short, seed 3, layout inproc; non-default:")
    assert "channel.loss=0.2" in line and "itc.fixed.green_s=20.0" in line
    assert "drain_s" not in line  # a default is not named
    assert settings_line(resolve_config().to_dict()).endswith("; defaults otherwise")


def test_the_settings_line_of_a_summary_read_back_names_no_default_list() -> None:
    """A summary's config comes back from JSON with lists where the defaults hold tuples."""
    from sim.cli.commands import settings_line

    config = json.loads(json.dumps(resolve_config(sets=["seed=2"]).to_dict()))
    assert settings_line(config).endswith("; defaults otherwise")
