"""The CLI's one scan of the installed packages' entry points answers as the standard library does."""

from __future__ import annotations

import importlib.metadata as metadata

import pytest

from vista_cli import entry_point_scan


@pytest.fixture
def installed():
    entry_point_scan.install()
    yield
    entry_point_scan.uninstall()


def _names(eps) -> list[tuple[str, str, str]]:
    return sorted((e.group, e.name, e.value) for e in eps)


def test_same_answers_from_one_scan(installed):
    original = metadata.entry_points.__wrapped__
    expected = {g: _names(original(group=g)) for g in ("console_scripts", "pydantic", "mujoco.plugins", "fsspec.specs")}
    expected_named = _names(original(group="console_scripts", name="vista"))
    assert expected_named == [("console_scripts", "vista", "vista_cli.main:cli")]  # this project's own script
    assert expected["console_scripts"] and expected["fsspec.specs"]  # groups that exist here: the test can fail

    for g, want in expected.items():
        assert _names(metadata.entry_points(group=g)) == want
    assert _names(metadata.entry_points(group="console_scripts", name="vista")) == expected_named
    everything = metadata.entry_points()  # no selection: every group, as the standard library's SelectableGroups
    assert set(everything.groups) == set(original().groups)
    assert _names(everything.select(group="fsspec.specs")) == expected["fsspec.specs"]


def test_scans_once(monkeypatch):
    entry_point_scan.uninstall()  # an earlier test's in-process `vista score` may have installed it
    calls = []
    real = metadata.entry_points

    def counted(**params):
        calls.append(params)
        return real(**params)

    monkeypatch.setattr(metadata, "entry_points", counted)
    try:
        entry_point_scan.install()
        entry_point_scan.install()  # idempotent: not wrapped twice
        for g in ("pydantic", "mujoco.plugins", "numcodecs.codecs"):
            metadata.entry_points(group=g)
        metadata.entry_points()
        assert calls == [{}]  # one full scan, every selection answered from it
    finally:
        entry_point_scan.uninstall()
    assert metadata.entry_points is counted  # restored


def test_the_cli_installs_it_for_the_scoring_commands_only(tmp_path, monkeypatch):
    from vista_cli.main import main
    from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

    monkeypatch.setenv("MUJOCO_GL", "disable")
    monkeypatch.setenv("VISTA_WARM", "0")  # run here, not on a warm scorer
    write_episodes([synth_episode(7, SynthConfig(image_size=16, n_waypoints=1))], "fastumi_hdf5", tmp_path, "ep", fps=30.0)
    entry_point_scan.uninstall()  # an earlier test's in-process `vista score` may have installed it
    try:
        assert main(["formats"]) == 0
        assert not hasattr(metadata.entry_points, "__wrapped__")  # a command that may be a long-running one: stdlib
        assert main(["precheck", str(tmp_path)]) == 0
        assert hasattr(metadata.entry_points, "__wrapped__")
    finally:
        entry_point_scan.uninstall()
