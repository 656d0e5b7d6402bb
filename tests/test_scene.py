"""Scene validation: every bad value gives one line naming the key path and the value."""

from __future__ import annotations

import subprocess

import pytest
from conftest import SCENES, cli_command, cli_env

from muscle_fenics.apps.cli import main
from muscle_fenics.config.scene import SceneError, load_scene, scene_from_dict
from muscle_fenics.core.options import Scheme
from muscle_fenics.laws.materials import MUSCLE, N_PER_CM2

BOX = """
[geometry]
kind = "box"
size = [0.03, 0.01, 0.01]
[grid]
cells = [3, 1, 1]
[solver]
scheme = "quasistatic"
dt = 0.5
t_end = 1.0
"""

# (what is changed, the TOML that changes it, text the message must contain)
BAD = [
    ("unknown section", "[geometri]\nkind = 'box'", "geometri"),
    ("unknown key", "[solver]\nschem = 'newton'", "solver.schem"),
    ("wrong type", "[solver]\ndt = 'fast'", "solver.dt = 'fast'"),
    ("dt <= 0", "[solver]\ndt = -0.001", "solver.dt = -0.001"),
    ("zero dt", "[solver]\ndt = 0", "solver.dt = 0"),
    ("activation > 1", "[activation]\nconstant = 1.5", "activation.constant = 1.5"),
    ("activation < 0", "[activation]\nconstant = -0.1", "activation.constant = -0.1"),
    ("negative modulus", "[materials.muscle]\nK = -5.0", "materials.muscle.K = -5.0"),
    ("zero shear modulus", "[materials.muscle]\nC10 = 1.0\nC01 = -1.0", "materials.muscle"),
    ("unknown scheme", "[solver]\nscheme = 'rk4'", "solver.scheme = 'rk4'"),
    ("forcing >= 1/2", "[solver]\nnewton_forcing = 0.9", "solver.newton_forcing = 0.9"),
    ("bad enum", "[geometry]\nkind = 'sphere'", "geometry.kind = 'sphere'"),
    ("missing mesh file", "[geometry]\nkind = 'surface'\nfile = 'nope.stl'", "geometry.file"),
    ("negative box size", "[geometry]\nkind = 'box'\nsize = [0.03, -0.01, 0.01]",
     "geometry.size"),
    ("short array", "[geometry]\nkind = 'box'\nsize = [0.03, 0.01]", "geometry.size"),
    ("zero cells", "[grid]\ncells = 0", "grid.cells = 0"),
    ("bool for int", "[grid]\nsamples = true", "grid.samples = True"),
    ("roller on a muscle", "[boundary]\nkind = 'roller'", "boundary.kind = 'roller'"),
    ("dt > t_end", "[solver]\ndt = 2.0\nt_end = 1.0", "solver.dt = 2.0"),
    ("negative density", "[materials]\ndensity = -1060.0", "materials.density = -1060.0"),
    ("tendon wider than belly", "[geometry]\ntendon_radius = 0.05", "geometry.tendon_radius"),
    ("not TOML", "[solver\ndt = 1", "not valid TOML"),
    ("energy sampling out of range", "[grid]\nenergy_sampling = 0.0", "grid.energy_sampling"),
    ("energy sampling, full volumetric rule",
     "[grid]\nenergy_sampling = 0.5\nvolumetric = 'full'", "grid.energy_sampling = 0.5"),
    ("energy sampling on triquadratic hexes", "[grid]\nenergy_sampling = 0.5\ndegree = 2",
     "grid.energy_sampling = 0.5"),
    ("trilinear serendipity hexes", "[grid]\nelement = 'serendipity'",
     "grid.element = 'serendipity': the serendipity hex is quadratic: it needs degree = 2"),
    ("an unknown hex element", "[grid]\nelement = 'hermite'", "grid.element"),
    ("grid degree 3", "[grid]\ndegree = 3", "grid.degree"),
    ("aspect with a fixed lattice", "[geometry]\nkind = 'box'\n[grid]\ncells = [3, 1, 1]\n"
     "aspect = 0.5", "grid.aspect = 0.5"),
    ("ghost band out of range", "[grid]\nghost_band = 1.5", "grid.ghost_band = 1.5"),
    ("insertion moved on a box", "[geometry]\nkind = 'box'\n[grid]\ncells = [3, 1, 1]\n"
     "[boundary]\nkind = 'roller'\ninsertion_displacement = [0.001, 0.0, 0.0]",
     "boundary.insertion_displacement"),
]


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("what, text, expected", BAD, ids=[b[0] for b in BAD])
def test_bad_scene_is_one_clear_line(tmp_path, capsys, what, text, expected):
    scene = tmp_path / "bad.toml"
    scene.write_text(text)
    status = main(["check", str(scene)])
    err = capsys.readouterr().err
    assert status == 2, what
    assert expected in err, err
    assert err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.skip_in_parallel
def test_non_closed_surface_file_is_an_error(tmp_path, capsys):
    import meshio

    from muscle_fenics.meshes.box import box_surface

    v, t = box_surface((0.01, 0.01, 0.01))
    meshio.write(tmp_path / "open.stl", meshio.Mesh(v, [("triangle", t[:-1])]))
    (tmp_path / "s.toml").write_text("[geometry]\nkind = 'surface'\nfile = 'open.stl'\n")
    assert main(["check", str(tmp_path / "s.toml")]) == 2
    err = capsys.readouterr().err
    assert "not closed" in err and "s.toml" in err


@pytest.mark.skip_in_parallel
def test_cli_subprocess_exit_status_and_stderr(tmp_path):
    scene = tmp_path / "bad.toml"
    scene.write_text("[solver]\ndt = -1.0\n")
    proc = subprocess.run(cli_command("run", str(scene), "--out", str(tmp_path / "o")),
                          capture_output=True, text=True, env=cli_env())
    assert proc.returncode == 2
    assert "solver.dt = -1.0: must be > 0" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()


def test_defaults_are_the_papers_values_in_pa():
    """The tendon's are the paper's; the muscle's are the Yeoh form of the paper's (C10 + C01,
    C20 + C02 + C11; N/cm² × 1e4)."""
    scene = scene_from_dict({})
    assert scene.materials.muscle.C10 == pytest.approx((6.43 - 3.81) * N_PER_CM2)
    assert scene.materials.muscle.C20 == pytest.approx((0.94 + 0.0005 - 0.0043) * N_PER_CM2)
    assert scene.materials.muscle.C01 == scene.materials.muscle.C11 == 0.0
    assert scene.materials.tendon.C20 == pytest.approx(800 * 1e4)
    assert scene.materials.muscle.K == pytest.approx(5e4 * 1e4)
    assert scene.materials.muscle.law() == MUSCLE


def test_partial_law_override_keeps_the_other_constants():
    scene = scene_from_dict({"materials": {"muscle": {"C10": 1e5}}})
    assert scene.materials.muscle.C10 == 1e5
    assert scene.materials.muscle.C20 == MUSCLE.C20
    assert scene.materials.muscle.K == MUSCLE.K


def test_overrides_are_parsed_as_toml_and_validated(tmp_path):
    path = tmp_path / "box.toml"
    path.write_text(BOX)
    scene = load_scene(path, ["solver.scheme=newton", "solver.dt=0.25",
                              "grid.cells=[6, 2, 2]", "boundary.stretch = 1.1"])
    assert scene.solver.scheme == Scheme.NEWTON
    assert scene.solver.dt == 0.25
    assert scene.grid.cells == (6, 2, 2)
    assert scene.boundary.stretch == 1.1
    with pytest.raises(SceneError, match=r"solver\.dt = -1"):
        load_scene(path, ["solver.dt=-1"])
    with pytest.raises(SceneError, match=r"solver\.nope"):
        load_scene(path, ["solver.nope=1"])
    with pytest.raises(SceneError, match="section.key=value"):
        load_scene(path, ["solver.dt"])


def test_shipped_scenes_are_valid():
    for path in sorted(SCENES.glob("*.toml")):
        load_scene(path)


def test_scene_is_frozen():
    scene = scene_from_dict(dict(solver={"dt": 0.01}))
    with pytest.raises(AttributeError):
        scene.solver.dt = 1.0  # type: ignore[misc]
