"""Fiber exporters: HAIR bytes and round trip, PLY/OBJ reloaded by trimesh, npz, USD, atomicity, export_fibers."""

from __future__ import annotations

import struct
import sys

import numpy as np
import pytest
import torch
import trimesh

import ems_lightning.export as export
from ems_lightning.errors import ConfigError, DataError
from ems_lightning.export import (
    available_formats,
    export_fibers,
    read_hair,
    read_npz,
    write_hair,
    write_npz,
    write_obj,
    write_ply,
    write_usd,
)
from ems_lightning.export import hair as hair_module
from ems_lightning.geometry.fibers import PaddedFibers


def _fibers(seed: int = 0, n: int = 6, t: int = 7) -> PaddedFibers:
    """Variable-length float32 fibers with a 1-point fiber, a full one and NaN padding."""
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(n, t, 3)).astype(np.float32)
    counts = rng.integers(2, t + 1, size=n)
    counts[1], counts[-1] = 1, t
    points[np.arange(t)[None, :] >= counts[:, None]] = np.nan  # padding is garbage, never read
    return PaddedFibers(torch.from_numpy(points), torch.from_numpy(counts))


def _flat(fibers: PaddedFibers) -> np.ndarray:
    return fibers.points.numpy()[fibers.valid.numpy()]


def _fiber_of_vertex(counts) -> np.ndarray:
    return np.repeat(np.arange(len(counts)), np.asarray(counts))


def _expected_edges(counts) -> set[tuple[int, int]]:
    edges, start = set(), 0
    for c in np.asarray(counts).tolist():
        edges |= {(start + j, start + j + 1) for j in range(c - 1)}
        start += c
    return edges


def _assert_one_line_naming(err: pytest.ExceptionInfo, path) -> None:
    assert str(path) in str(err.value)
    assert "\n" not in str(err.value)


# ---------------------------------------------------------------- HAIR


def test_hair_header_and_body_bytes_are_the_hand_computed_ones(tmp_path):
    points = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0.5, 0.25, -1], [9, 9, 9], [9, 9, 9]]], np.float32)
    path = write_hair(tmp_path / "hand.hair", points, counts=[3, 1], thickness=0.5, color=(1.0, 0.5, 0.25), info="test")
    data = path.read_bytes()
    header = bytes.fromhex(
        "48414952"  # "HAIR"
        "02000000"  # 2 strands
        "04000000"  # 4 points
        "03000000"  # flags: segments + points arrays
        "02000000"  # default segments: the longest strand's
        "0000003f"  # default thickness 0.5
        "00000000"  # default transparency 0
        "0000803f" "0000003f" "0000803e"  # default colour (1, 0.5, 0.25)
    ) + b"test" + bytes(84)
    body = bytes.fromhex(
        "0200" "0000"  # segments: 2 and 0
        + "00000000" * 3  # (0, 0, 0)
        + "0000803f" + "00000000" * 2  # (1, 0, 0)
        + "0000803f" * 2 + "00000000"  # (1, 1, 0)
        + "0000003f" "0000803e" "000080bf"  # (0.5, 0.25, -1)
    )
    assert len(header) == 128 and len(data) == 128 + 4 + 4 * 12
    assert data == header + body


def test_hair_round_trips_points_counts_and_attributes_exactly(tmp_path):
    fibers = _fibers()
    n, t = fibers.points.shape[:2]
    rng = np.random.default_rng(1)
    thickness = rng.uniform(0.001, 0.002, size=(n, t)).astype(np.float32)  # per point
    color = rng.uniform(size=(n, 3)).astype(np.float32)  # per fiber
    transparency = rng.uniform(size=n).astype(np.float32)  # per fiber
    path = write_hair(tmp_path / "b.hair", fibers, thickness=thickness, color=color, transparency=transparency,
                      info="round trip")
    points, counts, extras = read_hair(path)

    assert counts.tolist() == fibers.counts.tolist()
    assert points.dtype == np.float32 and points.shape == (n, t, 3)
    valid = fibers.valid.numpy()
    np.testing.assert_array_equal(points[valid], _flat(fibers))
    assert (points[~valid] == 0).all()
    np.testing.assert_array_equal(extras["thickness"][valid], thickness[valid])
    np.testing.assert_array_equal(extras["color"][valid], np.repeat(color, counts, axis=0))
    np.testing.assert_array_equal(extras["transparency"][valid], np.repeat(transparency, counts))
    assert extras["flags"] == 0b11111 and extras["info"] == "round trip"


def test_hair_without_attribute_arrays_keeps_header_defaults(tmp_path):
    fibers = _fibers(seed=2)
    path = write_hair(tmp_path / "d.hair", fibers)
    points, counts, extras = read_hair(path)
    assert extras["flags"] == 0b11
    assert extras["thickness"] == pytest.approx(export.DEFAULT_THICKNESS)
    np.testing.assert_allclose(extras["color"], hair_module.DEFAULT_COLOR, rtol=1e-6)
    assert extras["transparency"] == 0.0 and extras["info"] == "ems_lightning"
    np.testing.assert_array_equal(points[fibers.valid.numpy()], _flat(fibers))


def test_read_hair_uses_default_segments_without_a_segments_array(tmp_path):
    flat = np.arange(2 * 3 * 3, dtype="<f4").reshape(6, 3)
    header = b"HAIR" + struct.pack("<IIII", 2, 6, 0b10, 2) + struct.pack("<5f", 1, 0, 1, 1, 1) + bytes(88)
    path = tmp_path / "nosegments.hair"
    path.write_bytes(header + flat.tobytes())
    points, counts, _ = read_hair(path)
    assert counts.tolist() == [3, 3]
    np.testing.assert_array_equal(points.reshape(6, 3), flat)


def _malformed(data: bytes, case: str) -> bytes:
    if case == "truncated":
        return data[:-5]
    if case == "trailing":
        return data + b"\0\0\0\0"
    if case == "magic":
        return b"HAIX" + data[4:]
    if case == "header":
        return data[:100]
    if case == "flags":
        return data[:12] + struct.pack("<I", 0b100011) + data[16:]
    if case == "segments":  # the strands' points no longer add up to the header's count
        return data[:128] + struct.pack("<H", 3) + data[130:]
    if case == "default_segments":  # no segments array: 2**32 - 1 strands claimed, no points, 128 bytes
        return data[:4] + struct.pack("<III", 2**32 - 1, 0, 0b10) + data[16:128]
    if case == "no_points":
        return data[:12] + struct.pack("<I", 0b1) + data[16:]
    raise AssertionError(case)


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("truncated", "is truncated"),
        ("trailing", "has trailing bytes"),
        ("magic", "magic"),
        ("header", "shorter than the 128-byte header"),
        ("flags", "reserved flag bits"),
        ("segments", "is inconsistent"),
        ("default_segments", "is inconsistent"),
        ("no_points", "has no points array"),
    ],
)
def test_read_hair_rejects_a_malformed_file_naming_it(tmp_path, case, message):
    good = write_hair(tmp_path / "good.hair", _fibers()).read_bytes()
    path = tmp_path / f"bad-{case}.hair"
    path.write_bytes(_malformed(good, case))
    with pytest.raises(DataError, match=message) as err:
        read_hair(path)
    _assert_one_line_naming(err, path)


def test_read_hair_missing_file_is_a_data_error(tmp_path):
    with pytest.raises(DataError) as err:
        read_hair(tmp_path / "absent.hair")
    _assert_one_line_naming(err, tmp_path / "absent.hair")


def test_write_hair_rejects_bad_input_naming_the_file(tmp_path):
    fibers = _fibers()
    target = tmp_path / "x.hair"
    for kwargs in ({"thickness": np.ones(3)}, {"color": (1.0, 0.0)}, {"thickness": -1.0}, {"info": "x" * 89},
                   {"info": "café"}):
        with pytest.raises(ConfigError) as err:
            write_hair(target, fibers, **kwargs)
        _assert_one_line_naming(err, target)
    with pytest.raises(ConfigError, match="65535 segments"):
        write_hair(target, np.zeros((1, 65537, 3), np.float32))
    with pytest.raises(ConfigError, match="counts"):
        write_hair(target, fibers.points, counts=[0] * len(fibers))
    assert not target.exists()


# ---------------------------------------------------------------- PLY / OBJ


@pytest.mark.parametrize("binary", [True, False])
def test_ply_reloads_in_trimesh_as_a_path_of_per_fiber_edges(tmp_path, binary):
    fibers = _fibers(seed=3, n=8)
    path = write_ply(tmp_path / "f.ply", fibers, binary=binary)
    loaded = trimesh.load(path)
    assert isinstance(loaded, trimesh.path.Path3D)
    flat = _flat(fibers)
    assert len(loaded.vertices) == len(flat) == int(fibers.counts.sum())
    np.testing.assert_array_equal(np.asarray(loaded.vertices, np.float32), flat)
    pairs = [np.stack([line.points[:-1], line.points[1:]], axis=1) for line in loaded.entities]
    edges = {(int(a), int(b)) for a, b in np.sort(np.concatenate(pairs), axis=1)}
    assert edges == _expected_edges(fibers.counts)
    fiber = _fiber_of_vertex(fibers.counts)
    assert all(fiber[a] == fiber[b] for a, b in edges)  # no edge joins two fibers
    for line in loaded.entities:  # every polyline stays inside one fiber
        assert len(set(fiber[line.points].tolist())) == 1
    assert len(loaded.entities) == int((fibers.counts > 1).sum())  # fiber 1 has one point: a loose vertex


def test_obj_reloads_in_trimesh_and_its_polylines_follow_the_fibers(tmp_path):
    fibers = _fibers(seed=4, n=8)
    path = write_obj(tmp_path / "f.obj", fibers)
    loaded = trimesh.load(path)
    # trimesh's OBJ reader keeps the vertices and ignores line ("l") and point ("p") elements
    assert isinstance(loaded, trimesh.PointCloud)
    flat = _flat(fibers)
    assert len(loaded.vertices) == len(flat)
    np.testing.assert_array_equal(np.asarray(loaded.vertices, np.float32), flat)

    elements = [line.split() for line in path.read_text().splitlines() if line[:2] in ("l ", "p ")]
    assert len(elements) == len(fibers)
    start = 1
    for (kind, *indices), count in zip(elements, fibers.counts.tolist(), strict=True):
        assert kind == ("p" if count == 1 else "l")
        assert [int(i) for i in indices] == list(range(start, start + count))  # 1-based, root first
        start += count


def test_polylines_accept_empty_fiber_sets(tmp_path):
    empty = np.zeros((0, 4, 3), np.float32)
    assert "element vertex 0" in write_ply(tmp_path / "e.ply", empty, binary=False).read_text()
    assert write_obj(tmp_path / "e.obj", empty).read_text().count("\n") == 1
    points, counts, _ = read_hair(write_hair(tmp_path / "e.hair", empty))
    assert points.shape == (0, 1, 3) and counts.shape == (0,)


# ---------------------------------------------------------------- NPZ


def test_npz_round_trips_without_pickle(tmp_path):
    fibers = _fibers(seed=5)
    flags = np.array([True, False, True, False, False, True])
    path = write_npz(tmp_path / "f.npz", fibers, stopped=torch.from_numpy(flags), score=np.arange(6.0))
    with np.load(path, allow_pickle=False) as raw:
        assert sorted(raw.files) == ["counts", "points", "score", "stopped"]
        assert raw["points"].dtype == np.float32 and raw["counts"].dtype == np.int32
    points, counts, meta = read_npz(path)
    valid = fibers.valid.numpy()
    np.testing.assert_array_equal(points[valid], _flat(fibers))
    assert counts.tolist() == fibers.counts.tolist() and (points[~valid] == 0).all()
    np.testing.assert_array_equal(meta["stopped"], flags)
    np.testing.assert_array_equal(meta["score"], np.arange(6.0))


def test_npz_rejects_bad_meta_and_bad_files(tmp_path):
    fibers = _fibers()
    target = tmp_path / "x.npz"
    cases = (
        ({"points": np.zeros(6)}, "'points' is reserved"),
        ({"names": np.array(["a"] * 6, dtype=object)}, "must be numeric or bool"),
        ({"short": np.zeros(2)}, "must be per-fiber"),
    )
    for meta, message in cases:
        with pytest.raises(ConfigError, match=message) as err:
            write_npz(target, fibers, **meta)
        _assert_one_line_naming(err, target)
    assert not target.exists()
    bad = tmp_path / "bad.npz"
    for content in (b"not an archive", write_npz(tmp_path / "ok.npz", fibers).read_bytes()[:60]):
        bad.write_bytes(content)
        with pytest.raises(DataError) as err:
            read_npz(bad)
        _assert_one_line_naming(err, bad)
    np.savez(tmp_path / "nocounts.npz", points=np.zeros((1, 2, 3), np.float32))
    with pytest.raises(DataError, match="counts"):
        read_npz(tmp_path / "nocounts.npz")


# ---------------------------------------------------------------- atomicity


def test_a_write_failing_midway_leaves_no_file(tmp_path, monkeypatch):
    def fail_after_first_array(fh, arrays):
        fh.write(arrays[0].tobytes())
        raise OSError("disk full")

    monkeypatch.setattr(hair_module, "_write_arrays", fail_after_first_array)
    target = tmp_path / "out" / "brow.hair"
    with pytest.raises(OSError, match="disk full"):
        write_hair(target, _fibers())
    assert not target.parent.exists()  # not even the folder the write made for it

    target.parent.mkdir()
    target.write_bytes(b"previous")  # an existing file is kept whole
    with pytest.raises(OSError, match="disk full"):
        write_hair(target, _fibers())
    assert target.read_bytes() == b"previous"
    assert [p.name for p in target.parent.iterdir()] == ["brow.hair"]


def test_export_fibers_failing_format_leaves_earlier_files_whole_and_no_partial(tmp_path, monkeypatch):
    def broken_obj(path, fibers, counts=None):
        raise RuntimeError("boom")

    monkeypatch.setattr(export, "write_obj", broken_obj)
    with pytest.raises(RuntimeError, match="boom"):
        export_fibers(_fibers(), tmp_path, formats=("hair", "ply", "obj", "npz"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eyebrow.hair", "eyebrow.ply"]
    read_hair(tmp_path / "eyebrow.hair")


# ---------------------------------------------------------------- export_fibers


def test_export_fibers_writes_every_available_format(tmp_path):
    fibers = _fibers()
    fibers.meta.update(stopped_nonfinite=torch.zeros(len(fibers), dtype=torch.bool), num_stopped_nonfinite=0)
    paths = export_fibers(fibers, tmp_path / "brows", stem="subject1")
    assert tuple(paths) == available_formats()
    assert {p.name for p in paths.values()} == {f"subject1{export.SUFFIXES[f]}" for f in paths}
    assert all(p.is_file() and p.stat().st_mode & 0o004 for p in paths.values())  # readable by others
    _, _, meta = read_npz(paths["npz"])
    assert list(meta) == ["stopped_nonfinite"]
    assert export_fibers(fibers, tmp_path, formats="obj,ply").keys() == {"obj", "ply"}


@pytest.mark.parametrize("thickness", [-1.0, float("nan"), np.ones(2), "thin", True])
def test_export_fibers_checks_thickness_before_writing_any_format(tmp_path, thickness):
    with pytest.raises(ConfigError, match="thickness must be a scalar or") as err:
        export_fibers(_fibers(), tmp_path / "never", formats="ply,obj,hair", thickness=thickness)
    _assert_one_line_naming(err, tmp_path / "never" / "eyebrow")
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("formats", ["gltf", ("hair", "fbx"), ()])
def test_export_fibers_rejects_unknown_formats_before_writing(tmp_path, formats):
    with pytest.raises(ConfigError) as err:
        export_fibers(_fibers(), tmp_path / "never", formats=formats)
    assert "hair, ply, obj, npz, usd, usda" in str(err.value)
    if formats:
        assert "gltf" in str(err.value) or "fbx" in str(err.value)
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("formats", [1, True, {"npz": 1}])
def test_formats_that_are_not_names_are_config_errors(tmp_path, formats):
    with pytest.raises(ConfigError, match="formats must be a format name, 'a,b', a list of names or 'auto'"):
        export_fibers(_fibers(), tmp_path / "never", formats=formats)
    assert not (tmp_path / "never").exists()


def test_usd_is_optional(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pxr", None)  # `import pxr` now raises ImportError
    with pytest.raises(ConfigError, match=r"pip install 'ems_lightning\[usd\]'"):
        write_usd(tmp_path / "f.usd", _fibers())
    monkeypatch.setattr(export, "usd_available", lambda: False)
    assert "usd" not in available_formats()
    assert "usd" not in export_fibers(_fibers(), tmp_path)
    for name in ("usd", "usda"):
        with pytest.raises(ConfigError, match=f"format '{name}' needs pxr.*ems_lightning\\[usd\\]"):
            export_fibers(_fibers(), tmp_path, formats=[name])


def test_usda_is_the_same_stage_as_text_and_only_on_request(tmp_path):
    pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom

    fibers = _fibers(seed=3)
    assert "usda" not in export_fibers(fibers, tmp_path / "auto")  # auto: the binary .usd only
    paths = export_fibers(fibers, tmp_path, formats="usd,usda")
    assert paths["usda"].name == "eyebrow.usda" and paths["usda"].read_text().startswith("#usda 1.0")
    assert not paths["usd"].read_bytes().startswith(b"#usda")  # the binary crate
    stages = [Usd.Stage.Open(str(paths[name])) for name in ("usd", "usda")]
    text, binary = (UsdGeom.BasisCurves(s.GetPrimAtPath("/Eyebrow/fibers")) for s in stages)
    np.testing.assert_array_equal(np.asarray(text.GetPointsAttr().Get()), np.asarray(binary.GetPointsAttr().Get()))
    assert list(text.GetCurveVertexCountsAttr().Get()) == list(binary.GetCurveVertexCountsAttr().Get())


def test_usd_basis_curves_round_trip(tmp_path):
    pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom

    fibers = _fibers(seed=6)
    counts = fibers.counts.numpy()
    path = write_usd(tmp_path / "f.usda", fibers, width=0.002)
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.07)  # face width 2 units = 14 cm
    curves = UsdGeom.BasisCurves(stage.GetDefaultPrim().GetChild("fibers"))
    assert curves.GetTypeAttr().Get() == UsdGeom.Tokens.linear
    assert list(curves.GetCurveVertexCountsAttr().Get()) == np.maximum(counts, 2).tolist()
    points = np.asarray(curves.GetPointsAttr().Get(), np.float32)
    pts = fibers.points.numpy()
    expected = [pts[i, :c] if c > 1 else pts[[i, i], 0] for i, c in enumerate(counts)]
    np.testing.assert_array_equal(points, np.concatenate(expected))
    assert list(curves.GetWidthsAttr().Get()) == [pytest.approx(0.002)]
    assert curves.GetWidthsInterpolation() == UsdGeom.Tokens.constant

    per_fiber = write_usd(tmp_path / "g.usd", fibers, width=np.linspace(0.001, 0.002, len(fibers)))
    stage = Usd.Stage.Open(str(per_fiber))  # keep the stage alive while its prims are used
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Eyebrow/fibers"))
    assert curves.GetWidthsInterpolation() == UsdGeom.Tokens.uniform and len(curves.GetWidthsAttr().Get()) == 6
    with pytest.raises(ConfigError, match=r"\.usd, \.usda, \.usdc"):
        write_usd(tmp_path / "f.abc", fibers)
