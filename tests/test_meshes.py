"""Gmsh geometry scripts in meshes/: areas, tagged boundary lengths, vertices at point loads.

Runs in serial and under MPI (``mpiexec -n 2 python -m pytest test_meshes.py``): every sum is
over owned cells / facets and reduced over ranks.

Curved holes: gmsh puts the hole vertices on the circle, so each hole is an inscribed polygon
and the mesh covers, in excess, one circular segment per hole facet. A chord ``c`` of a circle
of radius ``r`` subtends ``t = 2 asin(c/2r)`` and bounds a segment of area
``r^2 (t - sin t)/2 <= r^2 t^3/12``; summed over a hole (``sum t = 2 pi``) the area excess is
``<= pi r^2 t_max^2 / 6``, and the perimeter deficit ``r (t - 2 sin(t/2)) <= r t^3/24`` sums to
``<= pi r t_max^2 / 12``. The tests check these a-priori bounds with the measured longest hole
facet, that they are < 1e-2 relative at the tested sizes, and that taking the segments (from
the measured chords) off recovers the exact area to round-off (and the angles sum to 2 pi).
"""

import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

import dolfinx_meshfree  # noqa: F401  (imports dolfinx_solver before dolfinx)
from dolfinx import mesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "meshes"))
import bittencourt_beam as beam
import bouchard_plate as plate
import dcb

comm = MPI.COMM_WORLD


def _sum(value):
    return comm.allreduce(float(value), op=MPI.SUM)


def _area(msh):
    """Area of the owned cells, summed over ranks."""
    n = msh.topology.index_map(2).size_local
    x = msh.geometry.x[msh.geometry.dofmaps[0][:n]][:, :, :2]
    e1, e2 = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
    return _sum(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum())


def _facets(msh, ft, tag):
    """``(n_facets, 2, 2)`` vertex coordinates of the owned facets tagged ``tag``."""
    n = msh.topology.index_map(1).size_local
    facets = ft.find(tag)
    facets = facets[facets < n]
    dofs = mesh.entities_to_geometry(msh, 1, facets)
    return msh.geometry.x[dofs][:, :, :2]


def _lengths(msh, ft, tag):
    p = _facets(msh, ft, tag)
    return np.linalg.norm(p[:, 1] - p[:, 0], axis=1)


def _check_boundary(msh, ft, expected):
    """Tags are ``expected`` (tag -> exact length), every exterior facet tagged exactly once."""
    tags = comm.allreduce(set(np.unique(ft.values).tolist()), op=MPI.BOR)
    assert tags == set(expected)
    msh.topology.create_connectivity(1, 2)
    n = msh.topology.index_map(1).size_local
    exterior = mesh.exterior_facet_indices(msh.topology)
    exterior = exterior[exterior < n]
    tagged = ft.indices[ft.indices < n]
    assert len(np.unique(tagged)) == len(tagged)
    assert np.array_equal(np.sort(tagged), np.sort(exterior))
    for tag, length in expected.items():
        if length is not None:
            assert np.isclose(_sum(_lengths(msh, ft, tag).sum()), length, rtol=1e-12)


def _min_vertex_distance(msh, point):
    x = msh.geometry.x[:, :2]
    d = np.linalg.norm(x - np.asarray(point), axis=1).min() if len(x) else np.inf
    return comm.allreduce(float(d), op=MPI.MIN)


def _check_holes(msh, ft, tag, centres, radius, h, exact_area):
    """Hole vertices on the circles; area / perimeter within the polygonal bound (see top)."""
    p = _facets(msh, ft, tag)
    dist = np.linalg.norm(p[:, :, None, :] - np.asarray(centres), axis=-1)  # (f, 2, holes)
    assert np.allclose(dist.min(axis=-1), radius, rtol=0, atol=1e-10)
    chords = np.linalg.norm(p[:, 1] - p[:, 0], axis=1)
    c_max = comm.allreduce(float(chords.max()) if len(chords) else 0.0, op=MPI.MAX)
    assert c_max <= 1.5 * h  # gmsh honours the size field on the holes
    t = 2 * np.arcsin(chords / (2 * radius))
    t_max = 2 * np.arcsin(c_max / (2 * radius))
    n_holes = len(centres)
    area = _area(msh)
    excess = area - exact_area
    bound = n_holes * np.pi * radius**2 * t_max**2 / 6
    assert 0 < excess <= bound
    segments = _sum((radius**2 * (t - np.sin(t)) / 2).sum())
    assert np.isclose(area - segments, exact_area, rtol=1e-12)
    perimeter = _sum(chords.sum())
    exact_perimeter = n_holes * 2 * np.pi * radius
    assert 0 < exact_perimeter - perimeter <= n_holes * np.pi * radius * t_max**2 / 12
    assert np.isclose(_sum(t.sum()), n_holes * 2 * np.pi, rtol=1e-12)
    return area, excess / exact_area, bound / exact_area


@pytest.mark.parametrize("h, h_min", [(0.5, None), (0.5, 0.25)])
def test_bouchard_plate(h, h_min):
    msh, ft = plate.bouchard_plate(comm, h=h, h_min=h_min)
    assert msh.geometry.dim == 2 and msh.topology.cell_name() == "triangle"
    exact = 200 - 2 * np.pi * 4
    assert np.isclose(plate.AREA, exact)
    _, rel, rel_bound = _check_holes(
        msh, ft, plate.HOLES, plate.HOLE_CENTRES, plate.HOLE_RADIUS, h, exact
    )
    assert rel < rel_bound < 1e-2
    _check_boundary(
        msh,
        ft,
        {
            plate.BOTTOM: 20.0,
            plate.TOP: 20.0,
            plate.LEFT: 10.0,
            plate.RIGHT: 10.0,
            plate.HOLES: None,
        },
    )
    for corner in (plate.BOTTOM_LEFT, plate.BOTTOM_RIGHT, plate.TOP_LEFT, plate.TOP_RIGHT):
        assert _min_vertex_distance(msh, corner) == 0.0


def test_bouchard_plate_grading():
    n_uniform = plate.bouchard_plate(comm, h=0.5)[0].topology.index_map(2).size_global
    msh, _ = plate.bouchard_plate(comm, h=0.5, h_min=0.25)
    n_graded = msh.topology.index_map(2).size_global
    # the band -3 < y < 5 holds ~78 % of the material and 4x its cell density: ~3.3x the
    # cells of the uniform mesh (measured 3.40x)
    assert 3.0 < n_graded / n_uniform < 3.8


@pytest.mark.parametrize("h, h_min", [(0.4, None), (0.5, 0.1)])
def test_bittencourt_beam(h, h_min):
    msh, ft = beam.bittencourt_beam(comm, h=h, h_min=h_min)
    assert msh.geometry.dim == 2 and msh.topology.cell_name() == "triangle"
    exact = 160 - 3 * np.pi * 0.25**2
    assert np.isclose(beam.AREA, exact)
    _, rel, rel_bound = _check_holes(
        msh,
        ft,
        beam.HOLES,
        beam.HOLE_CENTRES,
        beam.HOLE_RADIUS,
        h if h_min is None else h_min,
        exact,
    )
    assert rel < rel_bound < 1e-2
    _check_boundary(
        msh,
        ft,
        {beam.BOTTOM: 20.0, beam.TOP: 20.0, beam.LEFT: 8.0, beam.RIGHT: 8.0, beam.HOLES: None},
    )
    for point in (beam.SUPPORT_LEFT, beam.SUPPORT_RIGHT, beam.LOAD_POINT):
        assert _min_vertex_distance(msh, point) == 0.0
    # the supports / load split the edges: a vertex there even at a mesh size that skips them
    coarse, _ = beam.bittencourt_beam(comm, h=3.0)
    for point in (beam.SUPPORT_LEFT, beam.SUPPORT_RIGHT, beam.LOAD_POINT):
        assert _min_vertex_distance(coarse, point) == 0.0


@pytest.mark.parametrize("length, height", [(dcb.LENGTH, dcb.HEIGHT), (3.0, 0.8)])
def test_dcb(length, height):
    msh, ft = dcb.double_cantilever_beam(comm, h=0.1, length=length, height=height)
    assert msh.geometry.dim == 2 and msh.topology.cell_name() == "triangle"
    assert np.isclose(_area(msh), length * height, rtol=1e-12)
    _check_boundary(
        msh, ft, {dcb.BOTTOM: length, dcb.TOP: length, dcb.LEFT: height, dcb.RIGHT: height}
    )
    for corner in dcb.left_corners(height):
        assert _min_vertex_distance(msh, corner) == 0.0
    assert dcb.left_corners() == (dcb.TOP_LEFT, dcb.BOTTOM_LEFT)
    x = msh.geometry.x
    assert np.isclose(comm.allreduce(x[:, 1].min(), op=MPI.MIN), -height / 2)
    assert np.isclose(comm.allreduce(x[:, 1].max(), op=MPI.MAX), height / 2)
