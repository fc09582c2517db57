"""Measurement scripts under tools/ whose logic a table in the README rests on."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _tool(name: str):
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("supersample", [1, 2])
def test_per_cluster_counts_follow_each_clusters_integral_and_skip_dbscan_noise(supersample):
    """On the resampled map a cluster's K-Means runs on the sub-pixels nearest its pixels, which reach a
    quarter pixel beyond them."""
    per_cluster_roots = _tool("compare_cluster_counts").per_cluster_roots
    density = np.zeros((20, 40))
    density[2:5, 2:5] = 3 / 9        # cluster A: 9 pixels holding 3 roots
    density[10:12, 30:32] = 2 / 4    # cluster B: 4 pixels holding 2 roots
    density[17, 15] = 0.4            # one isolated pixel: DBSCAN noise at min_samples=2
    roots = per_cluster_roots(density, threshold=0.01, eps=1.5, min_samples=2, weight_power=2.0, seed=0,
                              supersample=supersample)
    m = 0.25 if supersample > 1 else 0.0
    in_a = (roots[:, 0] >= 2 - m) & (roots[:, 0] <= 4 + m) & (roots[:, 1] >= 2 - m) & (roots[:, 1] <= 4 + m)
    in_b = (roots[:, 0] >= 30 - m) & (roots[:, 0] <= 31 + m) & (roots[:, 1] >= 10 - m) & (roots[:, 1] <= 11 + m)
    assert roots.shape == (5, 2)
    assert in_a.sum() == 3 and in_b.sum() == 2


def test_per_cluster_counts_of_an_empty_map_are_empty():
    per_cluster_roots = _tool("compare_cluster_counts").per_cluster_roots
    assert per_cluster_roots(np.zeros((8, 8)), 0.01, 1.5, 2, 2.0, 0).shape == (0, 2)


def test_tools_compose_the_evaluate_config_with_their_overrides_and_a_prepared_dataset(tiny_dataset):
    from ems_lightning.evaluation.views import evaluate_config_and_data, iter_views

    cfg, dm = evaluate_config_and_data([f"data.root={tiny_dataset}", "pipeline/roots=density_count"])
    assert cfg.pipeline.roots.name == "density_count"
    assert dm.dataset_dir == tiny_dataset
    view = next(iter_views(dm, "val", 1))
    assert view.orientation.shape[0] == 3 and view.item["fibers"].shape[1:] == (20, 3)


def test_uniform_in_mask_is_flat_on_the_mask_and_keeps_the_integral():
    uniform_in_mask = _tool("ablate_root_density").uniform_in_mask
    mask = np.zeros((10, 12), bool)
    mask[2:6, 3:8] = True                       # 20 pixels
    density = uniform_in_mask(mask, 50.0)
    assert np.isclose(density.sum(), 50.0)
    assert np.allclose(density[mask], 2.5) and not density[~mask].any()
    assert not uniform_in_mask(np.zeros((4, 4), bool), 7.0).any()


def test_blurred_ground_truth_keeps_the_count_and_loses_the_per_root_peaks():
    blurred = _tool("ablate_root_density").blurred
    density = np.zeros((40, 60))
    density[18, 25] = density[20, 31] = 1.0     # two roots 6 px apart, well inside the image
    smooth = blurred(density, 3.0)
    assert np.isclose(smooth.sum(), 2.0, atol=1e-6)
    assert smooth.max() < 0.05 and smooth[19, 28] > 0.5 * smooth.max()   # the gap between the roots filled in
    edge = np.zeros((40, 60))
    edge[0, 0] = 1.0                            # a corner root loses the mass blurred off the image
    assert 0.2 < blurred(edge, 3.0).sum() < 0.5


def test_sampled_from_draws_pixels_in_proportion_to_the_density():
    sampled_from = _tool("ablate_root_density").sampled_from
    density = np.zeros((8, 10))
    density[2, 3], density[5, 7] = 3.0, 1.0     # (u, v) = (3, 2) three times as likely as (7, 5)
    uv = sampled_from(density, 4000, np.random.default_rng(0))
    assert uv.shape == (4000, 2)
    pixel = np.round(uv).astype(int)
    at_first = (pixel == [3, 2]).all(1)
    assert (at_first | (pixel == [7, 5]).all(1)).all()          # never off the two pixels
    assert np.all(np.abs(uv - pixel) <= 0.5)                    # jittered within the pixel
    assert 0.72 < at_first.mean() < 0.78                        # 3 : 1
    assert sampled_from(np.zeros((4, 4)), 5, np.random.default_rng(0)).shape == (0, 2)
    assert sampled_from(density, 0, np.random.default_rng(0)).shape == (0, 2)


def test_root_metrics_markdown_averages_each_variant_over_its_views():
    from ems_lightning.evaluation.roots import root_metrics_markdown

    rows = {
        "a": [{"dcd@0.04": 0.1, "nde@0.04": 2.0, "roots": 10, "mse": 0.5},
              {"dcd@0.04": 0.3, "nde@0.04": 4.0, "roots": 20, "mse": 1.5}],
        "b": [{"dcd@0.04": 0.05, "nde@0.04": 1.0, "roots": 7, "mse": float("nan")}],
    }
    text = root_metrics_markdown(rows, [0.04], "input", (("roots/view", "roots", ".0f"), ("MSE", "mse", ".3g")))
    assert text.splitlines() == [
        "| input | dcd@0.04 | nde@0.04 | roots/view | MSE |",
        "|---|---|---|---|---|",
        "| a | 0.2 | 3 | 15 | 1 |",
        "| b | 0.05 | 1 | 7 | – |",
    ]


def test_comma_floats_parses_a_list_option_without_taking_the_overrides():
    from ems_lightning.evaluation.views import comma_floats

    assert comma_floats("0,1, 1.5,") == [0.0, 1.0, 1.5]
    assert comma_floats("2") == [2.0]


@pytest.mark.parametrize("text", ["0", "1,-2", "nan", "inf", "", ","])
def test_comma_positive_floats_refuses_what_is_not_a_positive_number(text):
    import argparse

    from ems_lightning.evaluation.views import comma_positive_floats

    assert comma_positive_floats("0.9, 1,1.1") == [0.9, 1.0, 1.1]
    with pytest.raises(argparse.ArgumentTypeError):
        comma_positive_floats(text)


def test_export_weights_reads_the_command_and_commit_that_reproduce_sh_writes():
    provenance = _tool("export_weights").reproduction_provenance
    script = (TOOLS / "reproduce.sh").read_text()
    assert 'started at commit" \\\n       "\\`$COMMIT\\`' in script  # the header line parsed below
    header = ("# Reproduction results: preset `cpu`\n\nMade by `tools/reproduce.sh cpu outputs/reproduce/cpu` started "
              "at commit `4c02d6e00b82` on 2026-12-13. The script resumes: each stage below ran at the commit "
              "in its row.")
    assert provenance(header) == ("tools/reproduce.sh cpu outputs/reproduce/cpu", "4c02d6e00b82")
    assert provenance(header.replace("4c02d6e00b82", "4c02d6e00b82+dirty"))[1] == "4c02d6e00b82+dirty"
    assert provenance("Made by `x` at commit `abc123`") == ("x", "abc123")  # headers before the change
    assert provenance("# no provenance line") is None


def test_first_step_elevation_is_the_angle_over_the_skin_with_its_sign():
    import torch

    from ems_lightning.geometry import procedural_head

    first_step_elevation = _tool("measure_fiber_elevation").first_step_elevation
    head = procedural_head()
    samples = head.brow_samples(50_000)
    roots = samples.points[:3]
    normal = samples.normals[:3]
    tangent = np.cross(normal, [1.0, 0.0, 0.0])
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    angles = np.radians([30.0, -45.0, 0.0])  # away from the head, into it, along the skin
    step = np.cos(angles)[:, None] * tangent + np.sin(angles)[:, None] * normal
    points = np.stack([roots, roots + 0.014 * step, roots + 0.028 * step], axis=1)
    points = np.concatenate([points, np.repeat(roots[:1, None], 3, axis=1)])  # a fiber of one point: skipped
    counts = torch.tensor([3, 3, 2, 1])
    elevation = first_step_elevation(torch.from_numpy(points), counts, head)
    assert elevation.shape == (3,)
    np.testing.assert_allclose(elevation, [30.0, -45.0, 0.0], atol=0.5)


def _fake_reproduction(run: Path, names: tuple[str, ...], scale: float = 1.0) -> None:
    import torch

    for name in names:
        ckpt = run / "train" / name / "checkpoints" / "best.ckpt"
        ckpt.parent.mkdir(parents=True)
        torch.save({"state_dict": {"w": torch.full((4,), scale)}, "hyper_parameters": {}, "ems_module_type": name,
                    "epoch": 3}, ckpt)


def test_export_weights_writes_all_or_nothing(tmp_path, monkeypatch):
    """A refused export (a missing checkpoint, over the size limit) leaves ``--to`` byte for byte as it was:
    the bundled weights must never disagree with their manifest."""
    import json

    from ems_lightning.weights import WEIGHT_NAMES

    tool = _tool("export_weights")
    to = tmp_path / "weights"
    _fake_reproduction(tmp_path / "first", WEIGHT_NAMES)
    tool.export(tmp_path / "first", to, "cmd", "abc")
    (to / "NOTICE.txt").write_text("kept")  # what the folder holds besides an export's files
    (to / "archive").mkdir()
    (to / "archive" / "old.ckpt").write_bytes(b"old weights")
    (to / "latest").symlink_to("archive/old.ckpt")
    before = {p.name: p.read_bytes() for p in to.iterdir() if p.is_file() and not p.is_symlink()}
    assert set(before) == {"manifest.json", "NOTICE.txt", *(f"{n}.ckpt" for n in WEIGHT_NAMES)}
    _fake_reproduction(tmp_path / "partial", WEIGHT_NAMES[:1], scale=2.0)
    with pytest.raises(tool.ExportRefused, match="checkpoint not found"):
        tool.export(tmp_path / "partial", to, "cmd", "def")
    _fake_reproduction(tmp_path / "second", WEIGHT_NAMES, scale=2.0)
    monkeypatch.setattr(tool, "LIMIT_BYTES", 100)
    with pytest.raises(tool.ExportRefused, match="exceeds the 30 MB limit"):
        tool.export(tmp_path / "second", to, "cmd", "def")
    assert {p.name: p.read_bytes() for p in to.iterdir() if p.is_file() and not p.is_symlink()} == before
    monkeypatch.undo()
    tool.export(tmp_path / "second", to, "cmd", "def")
    assert (to / "NOTICE.txt").read_text() == "kept" and (to / "archive" / "old.ckpt").read_bytes() == b"old weights"
    assert (to / "latest").is_symlink() and str((to / "latest").readlink()) == "archive/old.ckpt"
    assert json.loads((to / "manifest.json").read_text())["commit"] == "def"
    assert (to / "rootfinder.ckpt").read_bytes() != before["rootfinder.ckpt"]


def test_an_added_weight_gets_its_own_provenance_and_survives_a_new_export(tmp_path):
    import json

    import torch

    from ems_lightning.weights import WEIGHT_NAMES

    tool = _tool("export_weights")
    to = tmp_path / "weights"
    _fake_reproduction(tmp_path / "run", WEIGHT_NAMES)
    tool.export(tmp_path / "run", to, "reproduce.sh cpu", "abc")
    before = {n: (to / f"{n}.ckpt").read_bytes() for n in WEIGHT_NAMES}
    extra = tmp_path / "photo.ckpt"
    torch.save({"state_dict": {"w": torch.ones(2)}, "hyper_parameters": {}, "ems_module_type": "oripredictor",
                "epoch": 9, "optimizer_states": [{}]}, extra)
    entry = tool.add_weight(to, "oripredictor_photo", extra, "train experiment=gabor_orientation", "fed")
    manifest = json.loads((to / "manifest.json").read_text())
    assert set(manifest["files"]) == {*WEIGHT_NAMES, "oripredictor_photo"}
    assert manifest["files"]["oripredictor_photo"] == entry
    assert entry["command"] == "train experiment=gabor_orientation" and entry["trained_at_commit"] == "fed"
    assert manifest["commit"] == "abc"
    assert manifest["total_bytes"] == sum(f["bytes"] for f in manifest["files"].values())
    assert "optimizer_states" not in torch.load(to / "oripredictor_photo.ckpt", weights_only=True)
    assert {n: (to / f"{n}.ckpt").read_bytes() for n in WEIGHT_NAMES} == before  # the reproduction's: untouched
    for bad in ("rootfinder", "not a name"):
        with pytest.raises(tool.ExportRefused, match="must be a new identifier"):
            tool.add_weight(to, bad, extra, "cmd", "fed")
    with pytest.raises(tool.ExportRefused, match="a checkpoint of module type 'oripredictor', but --add rootfinder_x"):
        tool.add_weight(to, "rootfinder_x", extra, "cmd", "fed")
    _fake_reproduction(tmp_path / "again", WEIGHT_NAMES, scale=2.0)
    tool.export(tmp_path / "again", to, "reproduce.sh cpu", "def")
    again = json.loads((to / "manifest.json").read_text())
    assert again["commit"] == "def" and again["files"]["oripredictor_photo"] == entry
    assert (to / "oripredictor_photo.ckpt").is_file()


def test_fiber_heights_are_the_exact_heights_of_the_points_after_the_root():
    from ems_lightning.geometry import procedural_head

    fiber_heights = _tool("measure_skin_heights").fiber_heights
    head = procedural_head()
    samples = head.brow_samples(50_000, seed=0)
    roots, normals = samples.points[:2], samples.normals[:2]
    offsets = np.array([0.0, 0.001, -0.0005, 0.004])  # the root, above, inside, higher
    fibers = roots[:, None] + offsets[None, :, None] * normals[:, None]
    heights = fiber_heights(fibers, head)
    assert heights.shape == (2, 3)
    np.testing.assert_allclose(heights, np.tile(offsets[1:], (2, 1)), atol=2e-5)  # the skin curves a little


def test_growth_directions_count_the_fibers_growing_away_from_the_midline():
    tool = _tool("measure_growth_directions")
    # (n, T=3, 3) padded fibers: two lateral and one medial on the x>0 brow, one lateral on x<0, one
    # glabella fiber (|x| < 0.15) that is left out; the last has 2 valid points and zero padding
    points = np.zeros((5, 3, 3))
    for i, (x, dx) in enumerate([(0.4, 0.01), (0.45, 0.02), (0.6, -0.01), (-0.5, -0.01), (0.05, 0.01)]):
        points[i] = [[x, 0.3, 0.9], [x + dx, 0.3, 0.9], [x + 2 * dx, 0.31, 0.9]]
    points[1, 2] = 0.0
    counts = np.array([3, 2, 3, 3, 3])
    roots, chord = tool.chords(points, counts)
    np.testing.assert_allclose(np.linalg.norm(chord, axis=1), 1.0)
    rows = tool.band_rows(roots, chord, [0.15, 0.55, 0.8])
    by_key = {(r["side"], r["band"]): r for r in rows}
    assert set(by_key) == {("x<0", (0.15, 0.55)), ("x>0", (0.15, 0.55)), ("x>0", (0.55, 0.8))}
    assert by_key[("x>0", (0.15, 0.55))]["fibers"] == 2 and by_key[("x>0", (0.15, 0.55))]["lateral"] == 1.0
    assert by_key[("x>0", (0.55, 0.8))]["lateral"] == 0.0 and by_key[("x<0", (0.15, 0.55))]["lateral"] == 1.0
    # fiber 0's chord is (0.02, 0.01, 0) / its norm; fiber 1's (the padding ignored) is pure +x
    assert by_key[("x>0", (0.15, 0.55))]["mean_lateral"] == pytest.approx((2 / np.sqrt(5) + 1) / 2)
    sides = {r["side"]: r for r in tool.side_rows(rows)}  # x>0: 2 of its 3 brow fibers grow laterally
    assert sides["x>0"]["fibers"] == 3 and sides["x>0"]["lateral"] == pytest.approx(2 / 3)
    assert sides["x<0"]["fibers"] == 1 and sides["x<0"]["lateral"] == 1.0


def test_photo_variants_are_the_named_perturbations_of_the_photo(tmp_path):
    import cv2

    tool = _tool("photo_variants")
    photo = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "p.png"), photo)
    paths = tool.write_variants(tmp_path / "p.png", tmp_path / "v", seed=1)
    assert [p.stem for p in paths] == list(tool.VARIANTS)
    read = {p.stem: cv2.imread(str(p)) for p in paths}
    np.testing.assert_array_equal(read["original"], photo)
    np.testing.assert_array_equal(read["mirror"], photo[:, ::-1])
    assert read["scale_0.6"].shape == (58, 77, 3) and read["scale_1.6"].shape == (154, 205, 3)
    assert read["gamma_0.6"].mean() > photo.mean() > read["gamma_1.6"].mean()  # brighter, darker
    assert 0 < np.abs(read["jpeg_q25"].astype(int) - photo).mean() < 60
    assert all(read[k].shape == photo.shape for k in ("rotate_plus8", "rotate_minus8", "jpeg_q25", "noise_0.03"))


def test_matched_random_roots_get_the_dbscan_count_of_each_view(tiny_dataset):
    from ems_lightning.evaluation.views import evaluate_config_and_data, iter_views
    from ems_lightning.pipeline import build_stage
    from ems_lightning.weights import default_weight

    score_views = _tool("compare_matched_random").score_views
    cfg, dm = evaluate_config_and_data([f"data.root={tiny_dataset}", "pipeline/roots=density",
                                        f"ckpt.rootfinder={default_weight('rootfinder')}"])
    roots = build_stage("roots", cfg.pipeline.roots)
    views = list(iter_views(dm, "val", 2))
    rows = score_views(roots, views)
    dbscan, drawn = rows.values()
    assert len(dbscan) == len(drawn) >= 1
    assert [r["roots"] for r in dbscan] == [r["roots"] for r in drawn]
    assert all(r["dcd@0.04"] > 0 and r["nde@0.01"] >= 0 for r in dbscan + drawn)


def test_view_tool_parser_reads_the_split_the_views_and_trailing_overrides():
    from ems_lightning.evaluation.views import view_tool_parser

    parser = view_tool_parser("a measurement")
    parser.add_argument("--eps", type=float, default=1.5)
    args = parser.parse_args(["--split", "test", "--views", "36", "ckpt.rootfinder=R", "data.seed=3"])
    assert (args.split, args.views, args.eps) == ("test", 36, 1.5)
    assert args.overrides == ["ckpt.rootfinder=R", "data.seed=3"]
    assert parser.parse_args([]).split == "val"  # the test split is for the tables


def test_run_tool_turns_the_projects_errors_into_one_line_and_exit_2(capsys):
    from ems_lightning.errors import ConfigError
    from ems_lightning.evaluation.views import evaluate_config_and_data, run_tool

    def needs_a_checkpoint():
        raise ConfigError("pipeline.roots.params.checkpoint (ckpt.rootfinder) is required")

    assert run_tool(needs_a_checkpoint, "sweep") == 2
    assert capsys.readouterr().err == "sweep: error: pipeline.roots.params.checkpoint (ckpt.rootfinder) is required\n"
    assert run_tool(lambda: evaluate_config_and_data(["nosuchkey=3"]), "tool") == 2  # Hydra's own error
    assert capsys.readouterr().err.startswith("tool: error: Could not override 'nosuchkey'.")
    assert run_tool(lambda: None, "tool") == 0
    with pytest.raises(ZeroDivisionError):  # a bug is still a traceback
        run_tool(lambda: 1 / 0, "tool")


def test_kmeans_seeding_variants_place_the_integral_count_and_two_are_the_strategy_itself():
    """The ``pixels`` and ``×2`` rows are exactly what :func:`extract_roots_2d` gives at ``supersample`` 1
    and 2, so the other rows differ from the default in their seeds or their iterations only."""
    from ems_lightning.data.density import density_map
    from ems_lightning.strategies.root_extraction import extract_roots_2d

    roots = np.random.default_rng(2).uniform([8, 8], [52, 22], (120, 2))
    density = density_map(roots, 30, 60)
    variants = _tool("compare_kmeans_seeding").variants
    placed = {name: place() for name, place in variants(density, 0.01, 2.0, 0).items()}
    assert len(placed) == 6 and all(uv.shape == (120, 2) for uv in placed.values())
    for name, factor in (("pixels", 1), ("×2 (the strategy's)", 2)):
        expected, _ = extract_roots_2d(density, threshold=0.01, count="integral", weight_power=2.0, supersample=factor)
        assert np.array_equal(placed[name], expected)
    assert not np.allclose(placed["seeds on ×2, no Lloyd"], placed["×2 (the strategy's)"])
    on_x3 = variants(density, 0.01, 2.0, 0, factor=3)["×3 (the strategy's)"]()  # the strategy's supersample
    assert np.array_equal(on_x3, extract_roots_2d(density, threshold=0.01, count="integral", supersample=3)[0])


def test_compare_checkpoints_sees_the_weights_not_the_bytes(tmp_path):
    """Two files that differ only in their recorded run (paths in the hyper-parameters) hold the same
    network; a changed value, shape, epoch or key is named."""
    import torch

    from ems_lightning.modules.checkpoints import MODULE_TYPE_KEY

    tool = _tool("compare_checkpoints")
    weights = {"w": torch.arange(6.0).reshape(2, 3), "n": torch.tensor(3)}

    def save(name, state, epoch=4, params="/run/a"):
        path = tmp_path / name
        torch.save({"state_dict": state, "epoch": epoch, MODULE_TYPE_KEY: "rootfinder",
                    "hyper_parameters": {"init_from": params}}, path)
        return str(path)

    first = save("a.ckpt", weights)
    assert tool.compare(first, save("b.ckpt", dict(weights), params="/elsewhere/b")) == []
    changed = {**weights, "w": weights["w"] + torch.tensor([[0, 0, 0.5], [0, 0, 0]])}
    assert tool.compare(first, save("c.ckpt", changed)) == ["w: values differ, max |a - b| = 0.5"]
    assert tool.compare(first, save("d.ckpt", weights, epoch=5)) == ["epoch: 4 against 5"]
    reshaped = {"w": weights["w"].reshape(3, 2), "extra": torch.zeros(1)}
    assert tool.state_dict_differences(weights, reshaped) == [
        "only in the first: n", "only in the second: extra", "w: (2, 3) torch.float32 against (3, 2) torch.float32"]


def test_kmeans_seeding_variants_of_an_all_zero_map_place_no_roots():
    placed = _tool("compare_kmeans_seeding").variants(np.zeros((20, 30)), 0.01, 2.0, 0)
    assert all(place().shape == (0, 2) for place in placed.values())


def test_tools_reading_user_files_answer_a_damaged_one_in_one_line(tmp_path, monkeypatch, capsys):
    """A damaged checkpoint or npz is the project's DataError: one line and exit 2, not a traceback."""
    import sys

    from ems_lightning.evaluation.views import run_tool
    from ems_lightning.weights import WEIGHT_NAMES

    (tmp_path / "eyebrow.npz").write_bytes(b"not a zip")
    monkeypatch.setattr(sys, "argv", ["measure_growth_directions", str(tmp_path)])
    assert run_tool(_tool("measure_growth_directions").main, "measure_growth_directions") == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("measure_growth_directions: error: ") and "eyebrow.npz" in err and "\n" not in err

    tool = _tool("export_weights")
    to = tmp_path / "weights"
    _fake_reproduction(tmp_path / "run", WEIGHT_NAMES)
    tool.export(tmp_path / "run", to, "cmd", "abc")
    before = {p.name: p.read_bytes() for p in to.iterdir()}
    (tmp_path / "bad.ckpt").write_bytes(b"PK\x03\x04 truncated")
    monkeypatch.setattr(sys, "argv", ["export_weights", "--add", f"extra={tmp_path / 'bad.ckpt'}", "--command", "x",
                                      "--to", str(to), "--commit", "abc"])
    assert tool.main() == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("export_weights: error: ") and "bad.ckpt" in err and err.endswith("left as it was)")
    assert {p.name: p.read_bytes() for p in to.iterdir()} == before


def test_train_once_copies_the_newest_best_checkpoint_then_marks_done_and_skips_a_done_network(tmp_path):
    """tools/train_once.sh: best.ckpt is the newest best-*.ckpt, DONE holds the commit, no temporary is left,
    and a second call with DONE present neither empties the folder nor runs the command."""
    import subprocess

    run = tmp_path / "net"
    fake_train = (f"mkdir -p {run}/checkpoints && echo old > {run}/checkpoints/best-001.ckpt "
                  f"&& echo new > {run}/checkpoints/best-002.ckpt")
    script = f"source {TOOLS / 'train_once.sh'}; train_once net {run} abc123 bash -c '{fake_train}'"
    first = subprocess.run(["bash", "-c", script], capture_output=True, text=True, check=True)
    assert (run / "checkpoints/best.ckpt").read_text() == "new\n" and (run / "DONE").read_text() == "abc123\n"
    assert sorted(p.name for p in run.rglob("*.tmp")) == [], first.stdout
    (run / "checkpoints/best-003.ckpt").write_text("newer\n")
    second = subprocess.run(["bash", "-c", script], capture_output=True, text=True, check=True)
    assert "done earlier" in second.stdout and (run / "checkpoints/best-003.ckpt").is_file()
    assert (run / "checkpoints/best.ckpt").read_text() == "new\n"
