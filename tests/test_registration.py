"""Registration of the generic muscle onto a target (muscle_fenics/apps/registration.py,
personalise.py, closest.py, attraction.py): exact closest points, the attraction term's
tangent, recovery of known similarity and affine transforms (surface, fibers), the registered
scene against the generic one, bad targets, 2 ranks against serial."""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np
import pytest
from conftest import SCENES, cli_in_process, jacobian_errors
from mpi4py import MPI

from muscle_fenics.apps.registration import solid_moments
from muscle_fenics.config.scene import load_scene
from muscle_fenics.meshes.cylinder import generalized_cylinder
from muscle_fenics.model.closest import TriangleSearch, project_on_triangles

# the parallel scene, light: 6 fibers × 4 segments, no springs
LIGHT = ["fibers.n_fibers=6", "fibers.segments_per_fiber=4", "tendon_springs.enabled=false",
         "registration.stages=4", "registration.stiffness=[1.0, 300.0]"]


def _brute(points, v, t):
    """The distance from each point to every triangle, the least kept (all pairs, numpy)."""
    m = len(t)
    best = []
    for chunk in np.array_split(points, max(1, len(points) * m // 200_000)):
        p = np.repeat(chunk, m, axis=0)
        q, _ = project_on_triangles(p, *(np.tile(v[t[:, k]], (len(chunk), 1))
                                         for k in range(3)))
        best.append(np.linalg.norm(q - p, axis=1).reshape(len(chunk), m).min(axis=1))
    return np.concatenate(best)


def test_the_projection_is_the_nearest_of_a_dense_sampling_of_the_triangle():
    """Independent of Ericson's region test (which the search and the brute force share): on
    random triangles the projected point lies in the triangle and is no farther than the
    nearest of 5 151 points sampling it, and no nearer than that minus the sampling's
    spacing."""
    rng = np.random.default_rng(2)
    n = 400
    a, b, c = (rng.normal(size=(n, 3)) for _ in range(3))
    p = rng.normal(scale=1.5, size=(n, 3))
    q, bary = project_on_triangles(p, a, b, c)
    assert np.all(bary >= -1e-12) and np.allclose(bary.sum(axis=1), 1.0)
    assert np.allclose(bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c, q, atol=1e-12)
    m = 100
    i, j = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
    keep = i + j <= m
    s, t = i[keep] / m, j[keep] / m  # (5151,)
    samples = (a[:, None] + s[None, :, None] * (b - a)[:, None]
               + t[None, :, None] * (c - a)[:, None])
    sampled = np.linalg.norm(samples - p[:, None], axis=2).min(axis=1)
    d = np.linalg.norm(q - p, axis=1)
    spacing = np.maximum(np.linalg.norm(b - a, axis=1), np.linalg.norm(c - a, axis=1)) / m
    assert np.all(d <= sampled + 1e-12)
    assert np.all(d >= sampled - spacing)


def test_closest_points_are_exact():
    v, t = generalized_cylinder(0.1, 0.02, 0.0085, 0.015, 12, 10)
    rng = np.random.default_rng(3)
    p = v[rng.integers(0, len(v), 300)] + rng.normal(scale=0.01, size=(300, 3))
    c = TriangleSearch(v, t).query(p)
    assert np.allclose(c.distance, _brute(p, v, t), rtol=0, atol=1e-14)
    assert np.allclose(c.barycentric.sum(axis=1), 1.0)
    assert np.all(c.barycentric >= -1e-12)
    rebuilt = np.einsum("nk,nkd->nd", c.barycentric, v[t[c.triangles]])
    assert np.allclose(rebuilt, c.points, atol=1e-14)
    on = TriangleSearch(v, t).query(v)
    assert on.distance.max() < 1e-15


def test_triangles_of_no_area_do_not_change_the_closest_points():
    """A closed surface with triangles of no area added (a repeated vertex, three repeated,
    collinear vertices: what scans hold): the same distances as without them, all finite."""
    v, t = generalized_cylinder(0.1, 0.02, 0.0085, 0.015, 12, 10)
    a, b = t[0, 0], t[0, 1]
    v = np.vstack([v, 0.5 * (v[a] + v[b])])  # on the edge a-b
    mid = len(v) - 1
    flat = np.array([[a, a, b], [a, a, a], [a, mid, b], [b, a, mid]])
    rng = np.random.default_rng(11)
    p = v[rng.integers(0, len(v), 300)] + rng.normal(scale=0.01, size=(300, 3))
    p = np.vstack([p, v[a] + 1e-3 * rng.normal(size=(20, 3))])  # near the flat ones
    plain = TriangleSearch(v, t).query(p)
    both = TriangleSearch(v, np.vstack([t, flat])).query(p)
    assert np.all(np.isfinite(both.distance)) and np.all(np.isfinite(both.barycentric))
    assert np.allclose(both.distance, plain.distance, rtol=0, atol=1e-15)


@pytest.mark.skip_in_parallel  # numpy and scipy only: no communicator in it
def test_closest_points_are_exact_on_a_scan_with_triangles_of_many_sizes():
    """The shipped rectus femoris scan (triangle radii 0.5-4.9 mm) against every triangle,
    points near and far from the surface."""
    import meshio
    from conftest import ROOT

    mesh = meshio.read(ROOT / "meshes" / "rectus_femoris.stl")
    v, t = mesh.points.astype(np.float64), mesh.cells_dict["triangle"].astype(np.int64)
    corners = v[t]
    radii = np.linalg.norm(corners - corners.mean(axis=1)[:, None], axis=2).max(axis=1)
    assert radii.max() > 8 * radii.min()
    search = TriangleSearch(v, t)
    rng = np.random.default_rng(5)
    p = np.vstack([v[rng.integers(0, len(v), 60)] + rng.normal(scale=0.004, size=(60, 3)),
                   v[rng.integers(0, len(v), 10)] + rng.normal(scale=0.1, size=(10, 3))])
    assert np.allclose(search.query(p).distance, _brute(p, v, t), rtol=0, atol=1e-15)


def test_solid_moments_of_a_box():
    from muscle_fenics.meshes.box import box_surface

    v, t = box_surface((0.3, 0.2, 0.1))
    V, c, cov = solid_moments(v + 1.0, t)
    assert np.isclose(V, 0.006) and np.allclose(c, [1.15, 1.1, 1.05])
    assert np.allclose(cov, np.diag(np.array([0.3, 0.2, 0.1]) ** 2 / 12.0))


def test_attraction_tangent_matches_central_differences():
    """Matrix (the regulariser) + attraction springs of both families, frozen: the SNES
    Jacobian against central differences of the SNES residual."""
    import dolfinx

    from muscle_fenics.apps.registration import regulariser_laws
    from muscle_fenics.config.describe import plan
    from muscle_fenics.core.options import ModelKind, Scheme, SolverOptions
    from muscle_fenics.discretise.discretisation import discretise
    from muscle_fenics.embedded.attraction import Attraction
    from muscle_fenics.physics.matrix import Matrix
    from muscle_fenics.solve.problem import Physics
    from muscle_fenics.stepping.stepper import Stepper

    scene = load_scene(SCENES / "parallel.toml", ["grid.cells=8"])
    p = plan(scene)
    comm = MPI.COMM_WORLD
    disc = discretise(p.muscle, ModelKind.EMBEDDED, p.grid, p.reference, comm)
    s = p.muscle.surface
    att = Attraction(disc.V, s.vertices, s.triangles)
    rng = np.random.default_rng(0)
    m = 50
    att.set_targets(1e6, s.vertices + rng.normal(scale=1e-3, size=s.vertices.shape),
                    (rng.normal(scale=0.01, size=(m, 3)), np.full(m, 1e-5),
                     rng.integers(0, len(s.triangles), m), rng.dirichlet(np.ones(3), m)))
    u = dolfinx.fem.Function(disc.V)
    matrix = Matrix(disc.quadrature, regulariser_laws(p.muscle.laws, 0.3))
    st = Stepper(Physics(u=u, energy=matrix.energy(u), bcs=[], update=lambda t: None,
                         vector_terms=[att]), SolverOptions(Scheme.QUASISTATIC), 1.0)
    x0 = st.x.copy()
    x0.array[:] = 1e-4 * rng.standard_normal(x0.array.shape)
    w = x0.copy()
    w.array[:] = rng.standard_normal(w.array.shape)

    assert jacobian_errors(st, x0, w, (1e-7,), comm)[0] < 1e-6


def _write_surface(path: Path, v, t):
    meshio.write(path, meshio.Mesh(v, [("triangle", t)]))


def _register(tmp: Path, target: Path, overrides, scene="parallel.toml"):
    from muscle_fenics.apps.personalise import personalise

    s = load_scene(SCENES / scene, [*LIGHT, *overrides])
    return personalise(s, tmp, str(target), log=lambda m: None)


def _shared_dir(tmp_path_factory, name):
    c = MPI.COMM_WORLD
    path = str(tmp_path_factory.mktemp(name)) if c.rank == 0 else None
    return Path(c.bcast(path, root=0))


def _read_lines(path: Path):
    m = meshio.read(path)
    seg = np.concatenate([c.data for c in m.cells if c.type == "line"])
    return m.points, seg


@pytest.mark.skip_in_parallel  # two ranks: test_two_ranks_equal_serial
@pytest.mark.parametrize("kind", ["similarity", "affine"])
def test_known_transform_is_recovered(kind, tmp_path_factory):
    """A rotated, moved and uniformly scaled copy (or one stretched along the muscle's axes)
    of the generic surface: the registered surface lies on it to below 1 % of the cell size
    and the fibers are the transform's image: lengths × s (similarity) or directions A d/|A d|
    (affine) within 1e-3."""
    from muscle_fenics.apps.registration import rotation_matrix

    out = _shared_dir(tmp_path_factory, kind)
    scene = load_scene(SCENES / "parallel.toml", LIGHT)
    from muscle_fenics.config.describe import make_surface, plan

    generic = make_surface(scene)
    if kind == "similarity":
        A = 1.3 * rotation_matrix((0.4, -0.7, 1.1))
    else:
        A = np.diag([1.15, 0.9, 1.05])
    c = np.array([0.2, -0.1, 0.05])
    target = out / "target.stl"
    if MPI.COMM_WORLD.rank == 0:
        _write_surface(target, generic.vertices @ A.T + c, generic.triangles)
    MPI.COMM_WORLD.barrier()
    s = _register(out, target, [])
    cell = float(np.cbrt(generic.volume / s["n_cells"]))
    assert s["max_forward_mm"] * 1e-3 < 0.01 * cell, s
    assert s["max_backward_mm"] * 1e-3 < 0.01 * cell, s
    assert s["min_det_F"] > 0.99
    if MPI.COMM_WORLD.size == 1 and kind == "similarity":  # `plot` draws a register folder
        from muscle_fenics.apps.plot import plot_run

        (figure,) = plot_run(out)
        assert figure.path.name == "registration.png" and figure.path.stat().st_size > 0
        assert figure.panels[0].startswith("Two-sided surface distance")
    x, seg = _read_lines(out / "fibers.xdmf")
    x0 = plan(scene).muscle.fibers.fibers
    d0 = x0.points[x0.segments[:, 1]] - x0.points[x0.segments[:, 0]]
    d1 = x[seg[:, 1]] - x[seg[:, 0]]
    if kind == "similarity":
        ratio = np.linalg.norm(d1, axis=1) / np.linalg.norm(d0, axis=1)
        assert np.allclose(ratio, 1.3, rtol=1e-3)
    else:
        e0 = d0 @ A.T
        e0 /= np.linalg.norm(e0, axis=1)[:, None]
        e1 = d1 / np.linalg.norm(d1, axis=1)[:, None]
        assert np.max(np.linalg.norm(e1 - e0, axis=1)) < 1e-3


@pytest.mark.slow
@pytest.mark.skip_in_parallel
def test_identity_registration_gives_the_generic_force(tmp_path):
    """Registered onto itself, the personalised scene (surface file, tendon surfaces, fiber,
    spring and held-point files) runs and gives the generic scene's tendon force."""
    from muscle_fenics.apps.simulation import build
    from muscle_fenics.config.describe import make_surface

    base = ["fibers.n_fibers=6", "fibers.segments_per_fiber=4", "solver.t_end=0.03",
            "activation.constant=0.5", "solver.scheme=newton"]
    # LIGHT drops them; the file path is tested here. Six fibers carry F0 = 40 N, less than
    # the tendon matrix alone holds at 4.9 %: the springs get the tendon's own cross-section
    base += ["tendon_springs.enabled=true", "tendon_springs.strain_at_max_force=0"]
    scene = load_scene(SCENES / "parallel.toml", [*LIGHT, *base])
    g = make_surface(scene)
    target = tmp_path / "self.stl"
    _write_surface(target, g.vertices, g.triangles)
    s = _register(tmp_path / "reg", target, base)
    assert s["max_forward_mm"] < 1e-6 and s["max_backward_mm"] < 1e-6
    generic = build(scene).run(tmp_path / "generic", progress=False)
    registered = build(load_scene(tmp_path / "reg" / "registered.toml")).run(
        tmp_path / "registered", progress=False)
    assert registered["status"] == "ok" and registered["n_cells"] == generic["n_cells"]
    assert registered["n_fibers"] == generic["n_fibers"]
    assert np.isclose(registered["peak_tendon_force_N"], generic["peak_tendon_force_N"],
                      rtol=1e-6)


@pytest.mark.slow
@pytest.mark.parallel_only
def test_two_ranks_equal_serial(tmp_path_factory):
    """The registration on COMM_WORLD (two ranks under mpirun) and on COMM_SELF give the same
    registered surface (two stages of one solve each: the partition, not the convergence, is
    under test)."""
    from muscle_fenics.apps.personalise import personalise
    from muscle_fenics.config.describe import make_surface

    out = _shared_dir(tmp_path_factory, "mpi")
    scene = load_scene(SCENES / "parallel.toml",
                       [*LIGHT, "registration.stages=2", "registration.icp_iterations=1"])
    g = make_surface(scene)
    target = out / "target.stl"
    if MPI.COMM_WORLD.rank == 0:
        v = g.vertices * np.array([1.2, 0.9, 1.1]) + 0.003 * np.sin(40 * g.vertices[:, [0]])
        _write_surface(target, v, g.triangles)
    MPI.COMM_WORLD.barrier()
    world = personalise(scene, out / "world", str(target), MPI.COMM_WORLD, lambda m: None)
    self_ = personalise(scene, out / f"self{MPI.COMM_WORLD.rank}", str(target), MPI.COMM_SELF,
                        lambda m: None)
    for k in ("mean_forward_mm", "mean_backward_mm", "volume_m3", "min_det_F"):
        assert np.isclose(world[k], self_[k], rtol=1e-6), (k, world[k], self_[k])


def _cli(args, tmp_path, capsys, monkeypatch):
    """``muscle-fenics register`` in this process: (exit status, stdout, stderr)."""
    return cli_in_process(capsys, monkeypatch, "register", *args, "--out", str(tmp_path / "o"))


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("case", ["open", "empty", "unreadable", "mm", "far-no-prealign"])
def test_bad_targets_exit_2_with_one_line(case, tmp_path, capsys, monkeypatch):
    from muscle_fenics.config.describe import make_surface

    scene = load_scene(SCENES / "parallel.toml")
    g = make_surface(scene)
    path = tmp_path / "target.stl"
    extra = []
    if case == "open":
        _write_surface(path, g.vertices, g.triangles[:-5])
    elif case == "empty":
        path.write_text("")
    elif case == "unreadable":
        path = tmp_path / "target.xyz"
        path.write_text("not a mesh")
    elif case == "mm":
        _write_surface(path, g.vertices * 1000.0, g.triangles)
    else:
        _write_surface(path, g.vertices + np.array([1.0, 0.0, 0.0]), g.triangles)
        extra = ["--set", "registration.prealign=none"]
    status, out, err = _cli([str(SCENES / "parallel.toml"), "--target", str(path), *extra,
                             *sum((["--set", o] for o in LIGHT), [])], tmp_path, capsys,
                            monkeypatch)
    assert status == 2, err + out
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "registration" in lines[0]
    if case == "mm":
        assert "1e+03×" in lines[0] or "1000×" in lines[0], lines[0]


@pytest.mark.slow
@pytest.mark.skip_in_parallel
def test_far_target_works_with_prealignment(tmp_path, capsys, monkeypatch):
    from muscle_fenics.config.describe import make_surface

    g = make_surface(load_scene(SCENES / "parallel.toml"))
    path = tmp_path / "target.stl"
    _write_surface(path, g.vertices + np.array([1.0, 0.5, 0.0]), g.triangles)
    status, _, err = _cli([str(SCENES / "parallel.toml"), "--target", str(path),
                           *sum((["--set", o] for o in LIGHT), [])], tmp_path, capsys,
                          monkeypatch)
    assert status == 0, err
    assert (tmp_path / "o" / "registered.toml").is_file()


# the personalised scene's file keys: bad files are one line naming the key
_GOOD_SURFACE = "[geometry]\nkind = 'surface'\nfile = 'm.stl'\ntendon_length = 0.0\n"


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("text, files, expected", [
    ("tendon_files = ['t.stl']", {"t.stl": "solid x\nendsolid x\n"}, "geometry.tendon_files[0]"),
    ("tendon_files = ['none.stl']", {}, "geometry.tendon_files[0]"),
    ("[fibers]\narchitecture = 'parallel'\nfile = 'f.vtu'", {"f.vtu": "junk"}, "fibers.file"),
    ("[fibers]\nfile = 'f.vtu'", {"f.vtu": "junk"}, "fibers.file"),
    ("[boundary]\nends_file = 'e.csv'", {"e.csv": "a,b\n1,2\n"}, "boundary.ends_file"),
    ("[boundary]\nends_file = 'e.csv'",
     {"e.csv": "end,x,y,z,area_m2\norigin,0,0,0,-1\ninsertion,0.1,0,0,1e-6\n"},
     "boundary.ends_file"),
    ("[boundary]\nends_file = 'e.csv'", {"e.csv": "end,x,y,z,area_m2\norigin,0,0,0,1e-6\n"},
     "boundary.ends_file"),
    ("[tendon_springs]\nenabled = true\nfile = 's.vtu'", {"s.vtu": "x"},
     "tendon_springs.cross_section"),
    ("[registration]\nstiffness = [10.0, 1.0]", {}, "registration.stiffness"),
], ids=["tendon-not-closed", "tendon-missing", "fibers-unreadable", "fibers-no-architecture",
        "ends-header", "ends-negative-area", "ends-no-insertion", "springs-no-cross-section",
        "stiffness-order"])
def test_bad_personalised_scene_files(tmp_path, capsys, text, files, expected):
    from muscle_fenics.apps.cli import main
    from muscle_fenics.config.describe import make_surface

    g = make_surface(load_scene(SCENES / "parallel.toml"))
    _write_surface(tmp_path / "m.stl", g.vertices, g.triangles)
    for name, content in files.items():
        (tmp_path / name).write_text(content)
    head, rest = (_GOOD_SURFACE + text, "") if not text.startswith("[") else (_GOOD_SURFACE,
                                                                              text)
    (tmp_path / "s.toml").write_text(head + "\n" + rest + "\n")
    status = main(["check", str(tmp_path / "s.toml")])
    err = capsys.readouterr().err
    assert status == 2, err
    assert expected in err, err
    assert err.count("\n") == 1 and "Traceback" not in err
