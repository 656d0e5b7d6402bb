"""Activation sources: constant, ramp, CSV; command-line replacement; bad files."""

from __future__ import annotations

import pytest
from conftest import SCENES

from muscle_fenics.config.describe import make_activation
from muscle_fenics.config.scene import SceneError, load_scene, scene_from_dict


def test_constant_and_ramp():
    assert make_activation(scene_from_dict({}))(0.3) == 0.0
    assert make_activation(scene_from_dict({"activation": {"constant": 0.4}}))(9.0) == 0.4
    a = make_activation(scene_from_dict(
        {"activation": {"ramp": {"t0": 0.1, "t1": 0.3, "a0": 0.2, "a1": 1.0}}}))
    assert a(0.0) == 0.2 and a(0.2) == pytest.approx(0.6) and a(1.0) == 1.0


def test_emg_burst_file_is_interpolated():
    scene = load_scene(SCENES / "parallel.toml")
    a = make_activation(scene)
    assert a(0.0) == 0.0 and 0.8 < max(a(t / 100) for t in range(100)) <= 1.0
    assert a(0.4025) == pytest.approx(0.5 * (a(0.400) + a(0.405)), rel=1e-9)


def test_command_line_constant_replaces_the_scene_source():
    scene = load_scene(SCENES / "parallel.toml", ["activation.constant=0.7"])
    assert scene.activation.file is None
    assert make_activation(scene)(0.5) == 0.7


def test_two_sources_are_an_error():
    with pytest.raises(SceneError, match="give one activation source"):
        scene_from_dict({"activation": {"constant": 0.5, "ramp": {"t1": 1.0}}})


@pytest.mark.parametrize("text, message", [
    ("t,a\n0,0\n", "header"),
    ("time_s,activation\n0,0\n0.1,1.5\n", "row 3: activation 1.5"),
    ("time_s,activation\n0,0\n0,0.5\n", "does not increase"),
    ("time_s,activation\n0,zero\n", "not two numbers"),
])
def test_bad_activation_files(tmp_path, text, message):
    (tmp_path / "a.csv").write_text(text)
    (tmp_path / "s.toml").write_text("[activation]\nfile = 'a.csv'\n")
    with pytest.raises(SceneError, match=message):
        make_activation(load_scene(tmp_path / "s.toml"))
