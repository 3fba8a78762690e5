"""The paper-reproduction sweeps compose and expand as documented; the table builder and plot are exact."""

from __future__ import annotations

import csv
import io
import json
import re
from pathlib import Path

import matplotlib.image
import pytest
from compose import CONF_DIR, SWEEP_SIZES, TINY, compose_config, compose_with_hydra
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf

import effgrasp.config  # noqa: F401  (registers the ``channels`` resolver)
from effgrasp.models.blocks import count_parameters
from experiments import paper
from experiments.jobs import find_jobs, varying_keys
from experiments.model_size import measure
from experiments.plot_scale_factor import plot_scale_factor
from experiments.reproduce_mini import sweep_jobs
from experiments.tables import build_table, main

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "sweeps"
# `launcher=X` once conf/train.yaml lists `- launcher: null` in its defaults; `+launcher=X` before that.
LAUNCHER_KEY = "launcher" if "- launcher:" in (CONF_DIR / "train.yaml").read_text() else "+launcher"


def test_every_experiment_has_an_expected_sweep_size():
    assert {p.stem for p in (CONF_DIR / "experiment").glob("*.yaml")} == set(SWEEP_SIZES)


@pytest.mark.parametrize("experiment", sorted(SWEEP_SIZES))
def test_experiment_sweep_expands_to_the_documented_jobs(experiment):
    cfg = compose_with_hydra([f"experiment={experiment}", *TINY])
    assert cfg.task_name == experiment
    jobs = sweep_jobs(cfg)
    assert len(jobs) == SWEEP_SIZES[experiment]
    assert len({tuple(job) for job in jobs}) == len(jobs)
    # a command-line value replaces the swept one (how reproduce-smoke keeps one fold / fewer seeds)
    if "data.fold" in cfg.hydra.sweeper.params:
        assert len(sweep_jobs(cfg, ["data.fold=0"])) == SWEEP_SIZES[experiment] // 5


def distinct_settings(jobs: list[list[str]]) -> list[list[str]]:
    """The jobs with the replicate keys (seed, fold) dropped, deduplicated."""
    kept = {tuple(o for o in job if not o.startswith(("seed=", "data.fold="))) for job in jobs}
    return [list(job) for job in sorted(kept)]


@pytest.mark.parametrize("experiment", sorted(SWEEP_SIZES))
def test_every_swept_setting_instantiates(experiment):
    base = compose_with_hydra([f"experiment={experiment}", *TINY])
    for job in distinct_settings(sweep_jobs(base)):
        cfg = compose_with_hydra([f"experiment={experiment}", *TINY, *job])
        net = instantiate(cfg.model)
        encoder = instantiate(cfg.representation)
        values = dict(o.lstrip("+").split("=", 1) for o in job)
        assert cfg.data.root.endswith("synthetic/train") and cfg.trainer.limit_train_batches == 2
        if experiment == "ablation":
            setting = values["experiment/ablation_setting"]
            assert type(encoder).__name__ == ("RectangleEncoder" if setting == "no_ggr" else "GaussianEncoder")
            assert cfg.model.rfbm == (setting != "no_rfbm") and cfg.model.mdafn == (setting != "no_mdafn")
            assert cfg.data.split == "image" and cfg.data.modality == "rgbd"
        if experiment == "scale_factor":
            assert encoder.T == int(values["representation.T"]) and encoder.sigma == values["representation.sigma"]
            assert cfg.data.split == "object"
        if experiment.startswith("cornell") or experiment == "jacquard":
            assert cfg.model.in_channels == {"d": 1, "rgb": 3, "rgbd": 4}[values.get("data.modality", cfg.data.modality)]
        if experiment == "cornell_iw":
            assert cfg.data.split == "image"
        if experiment == "cornell_ow":
            assert cfg.data.split == "object"
        if experiment == "model_size":
            assert cfg.latency.repeats > 0 and count_parameters(net) > 0


SEED_PAPER = Path(__file__).resolve().parents[2] / "shared" / "seed" / "000_117e1e704e5f8e6b.txt"


def _table_rows(tex: str, caption: str) -> list[list[str]]:
    """The body rows of the LaTeX table whose caption contains ``caption``: cells with ``\\textbf{}``,
    ``\\checkmark`` (-> "x") and ``$`` markup removed."""
    start = tex.index("\n", tex.index("\\begin{tabular}", tex.index(caption)))  # after the column spec
    body = tex[start : tex.index("\\end{tabular}", start)]
    rows = []
    for line in body.split("\\\\"):
        line = line.replace("\\hline", "").strip()
        if "&" not in line:
            continue
        cells = [re.sub(r"\\textbf\{([^}]*)\}", r"\1", c).replace("\\checkmark", "x").replace("$", "").replace("\\%", "%").strip()
                 for c in line.split("&")]
        rows.append(cells)
    return rows


@pytest.fixture(scope="module")
def seed_paper() -> str:
    if not SEED_PAPER.is_file():
        pytest.skip(f"the seed paper's source is not at {SEED_PAPER} (it lives in ../shared/seed)")
    return SEED_PAPER.read_text()


def test_cornell_and_jacquard_figures_are_the_papers(seed_paper):
    rows = _table_rows(seed_paper, "Different Methods on Cornell")
    ours = {row[1]: row for row in rows if "Efficient Grasping" in row[1]}
    for modality, name in (("d", "D"), ("rgb", "RGB"), ("rgbd", "RGB-D")):
        row = ours[f"Efficient Grasping-{name}"]
        assert paper.CORNELL[("image", modality)] == float(row[3])
        assert paper.CORNELL[("object", modality)] == float(row[4])
    rows = _table_rows(seed_paper, "Different Methods on Jacquard")
    ours = {row[1].strip(): float(row[2]) for row in rows if "Efficient Grasping" in row[1]}
    assert paper.JACQUARD == {"d": ours["Efficient Grasping-D"], "rgb": ours["Efficient Grasping-RGB"],
                              "rgbd": ours["Efficient Grasping-RGB-D"]}


def test_ablation_columns_are_the_papers_settings(seed_paper):
    """The settings table, read column by column from its check marks."""
    rows = {row[0].strip(): row[1:] for row in _table_rows(seed_paper, "different network Settings")}
    parsed = {
        (g == "x", r == "x", m == "x"): float(acc)
        for g, r, m, acc in zip(rows["+ GGR"], rows["+ RFBM"], rows["+ MDAFN"], rows["Acurracy (%)"], strict=True)
    }
    assert paper.ABLATION == parsed


def test_scale_factor_and_model_size_are_the_papers(seed_paper):
    best_t, best_acc = paper.SCALE_FACTOR_BEST
    assert re.search(rf"T = {best_t}\s*\$ , the model in object-wise split .* accuracy of {best_acc}", seed_paper)
    assert "{" + ",".join(map(str, paper.SCALE_FACTOR_VALUES)) + "}" in seed_paper.replace("\\right\\}", "}")
    rows = {row[0].split("~")[0].strip(): row[1:] for row in _table_rows(seed_paper, "Network size comparison")}
    assert rows["Ours"] == [paper.MODEL_SIZE["effgrasp"][0].replace("M", "million"), paper.MODEL_SIZE["effgrasp"][1].replace(" ", "")]
    assert rows["Morrison"] == [paper.MODEL_SIZE["ggcnn2"][0], paper.MODEL_SIZE["ggcnn2"][1].replace(" ", "")]


@pytest.mark.parametrize("launcher,target", [
    ("joblib", "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"),
    ("submitit_local", "hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher"),
    ("submitit_slurm", "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"),
])
def test_launchers_select_the_hydra_plugin(launcher, target):
    cfg = compose_with_hydra([f"{LAUNCHER_KEY}={launcher}", "experiment=ablation", "trainer=ddp"])
    assert cfg.hydra.launcher._target_ == target
    assert len(sweep_jobs(cfg)) == SWEEP_SIZES["ablation"]


def test_varying_keys_are_the_swept_setting_keys():
    jobs = find_jobs([FIXTURES / "ablation"])
    assert varying_keys(jobs) == ["experiment/ablation_setting"]
    assert varying_keys(jobs, exclude=()) == ["experiment/ablation_setting", "seed"]


EXPECTED_ABLATION = """\
# Impact of the network settings (ablation)

| Setting | GGR | RFBM | MDAFN | Ours | Paper | Runs | vs all (paired) |
|---|---|---|---|---|---|---|---|
| no GGR |  | ✓ | ✓ | 55.0 ± 7.1 (22/40; 95 % CI 39.8-69.3) | 97.8 | 2 | -30.0 (-44.1 to -14.4), p = 0.000488 *; per run -40.0, -20.0 |
| no RFBM | ✓ |  | ✓ | 70.0 (14/20; 95 % CI 48.1-85.5) | 94.4 | 1 + 1 failed | -20.0 (-40.7 to 1.0), p = 0.125 |
| no MDAFN | ✓ | ✓ |  | 75.0 (15/20; 95 % CI 53.1-88.8) | 96.6 | 1 + 1 failed | -15.0 (-39.3 to 11.5), p = 0.453 |
| all | ✓ | ✓ | ✓ | 85.0 ± 7.1 (34/40; 95 % CI 70.9-92.9) | 98.9 | 2 | reference |

- Test top-1 accuracy (%) of the val-selected checkpoint, mean ± std over seeds, then the test images right over the seeds with the Wilson 95 % interval of that count; paper: Cao et al., settings table (image-wise Cornell, RGB-D), whose columns are these rows.
- Paired: the row minus all in points on the same test images (its runs paired with all's of the same seed and fold through their predictions.csv, pooled over the pairs), Newcombe's 95 % interval for paired proportions, exact McNemar p; * below 5 % after Holm's correction over the table's comparisons. The pooled test compares these trained nets on these images: it leaves out how much a net varies with its training seed, which the per-run differences show.

Failed runs (2):
- `ablation/5` (experiment/ablation_setting=no_rfbm seed=1 experiment=ablation data=synthetic model=effgrasp_lite): no metrics.json (the job raised or did not finish)
- `ablation/7` (experiment/ablation_setting=no_mdafn seed=1 experiment=ablation data=synthetic model=effgrasp_lite): failed: RuntimeError: out of memory
"""


def test_ablation_table_from_fixture_is_exact(tmp_path):
    """Fixture test accuracies of 20 test scenes: all 18/16 (seeds 0/1), no GGR 10/12, no RFBM 14/(no
    metrics.json), no MDAFN 15/(failed: true) → means 85, 55, 70, 75 %, sample std sqrt(2·5²/1) = 7.07 for the
    pairs; pooled counts 34/40, 22/40, 14/20, 15/20 with their Wilson intervals. Paired with all (the fixtures'
    predictions.csv: all right on scenes 0-17 / 0-15; no GGR 0-9 / 4-15; no RFBM 2-15; no MDAFN 0-12, 18, 19):
    no GGR only-all 8 + 4 = 12 against 0 → -30 points, p = 2 / 2^12; no RFBM 4 against 0 → p = 2 / 2^4;
    no MDAFN 5 against 2 → p = 2 (1 + 7 + 21) / 2^7; Holm over the three marks only the first."""
    from effgrasp.compare import mcnemar_exact, paired_difference_interval

    table = build_table("ablation", [FIXTURES / "ablation"])
    assert table.markdown() == EXPECTED_ABLATION
    paths = table.write(tmp_path, "ablation")
    assert [p.name for p in paths] == ["ablation.md", "ablation.csv", "ablation.tex"]
    records = list(csv.DictReader(io.StringIO(paths[1].read_text())))
    assert [(r["setting"], r["mean"], r["runs"], r["failed"], r["paper"]) for r in records] == [
        ("no GGR", "55.0000", "2", "0", "97.8000"), ("no RFBM", "70.0000", "1", "1", "94.4000"),
        ("no MDAFN", "75.0000", "1", "1", "96.6000"), ("all", "85.0000", "2", "0", "98.9000")]
    assert float(records[0]["std"]) == pytest.approx(7.0711, abs=1e-4) and records[1]["std"] == ""
    assert [(r["correct"], r["images"]) for r in records] == [("22", "40"), ("14", "20"), ("15", "20"), ("34", "40")]
    assert [float(r["vs_ref_p"]) for r in records[:3]] == pytest.approx([2 / 2**12, 2 / 2**4, 58 / 2**7], rel=1e-4)
    assert [(r["vs_ref_only_row"], r["vs_ref_only_ref"], r["vs_ref_pairs"]) for r in records[:3]] == [
        ("0", "12", "2"), ("0", "4", "1"), ("2", "5", "1")]
    assert mcnemar_exact(0, 12) == 2 / 2**12
    low, high = paired_difference_interval({"both": 22, "only_a": 0, "only_b": 12, "neither": 6})
    assert (float(records[0]["vs_ref_low"]), float(records[0]["vs_ref_high"])) == pytest.approx(
        (100 * low, 100 * high), abs=1e-4)
    assert [r["vs_ref_significant"] for r in records] == ["True", "False", "False", ""]
    assert records[0]["vs_ref_per_run"] == "-40.0 -20.0"  # seed 0: 10 against 18 right; seed 1: 12 against 16
    latex = paths[2].read_text()
    assert ("no GGR &  & \\checkmark & \\checkmark & 55.0 $\\pm$ 7.1 (22/40; 95 \\% CI 39.8-69.3) & 97.8 & 2 & "
            "-30.0 (-44.1 to -14.4), p = 0.000488 *; per run -40.0, -20.0\\\\") in latex


EXPECTED_SCALE_FACTOR = """\
# Accuracy (%) against the Gaussian scale factor T

| T | σ = T px (ours) | σ = T px runs | σ = T px vs T = 16 px (paired) | σ = size / T (ours) | σ = size / T runs | σ = size / T vs T = 16 px (paired) | Paper |
|---|---|---|---|---|---|---|---|
| 4 | 65.0 ± 7.1 (26/40; 95 % CI 49.5-77.9) | 2 | -20.0 (-33.4 to -6.5), p = 0.00781 *; per run -30.0, -10.0 | 55.0 (11/20; 95 % CI 34.2-74.2) | 1 | -35.0 (-59.0 to -3.3), p = 0.0654 | n/r |
| 16 | 85.0 ± 7.1 (34/40; 95 % CI 70.9-92.9) | 2 | reference | 85.0 (17/20; 95 % CI 64.0-94.8) | 1 + 1 failed | -5.0 (-23.0 to 11.7), p = 1 | 97.8 (best) |

- Test top-1 accuracy (%) of the val-selected checkpoint, mean ± std over folds/seeds, then the test images right over the runs with the Wilson 95 % interval of that count.
- Paper: only the best point is given as a number (97.8 at T = 16, object-wise Cornell); the others are only drawn in its figure (n/r: not reported numerically), and it does not say whether σ is T pixels or the rectangle size / T.
- Paired: the row minus T = 16, σ = T px in points on the same test images (its runs paired with T = 16, σ = T px's of the same seed and fold through their predictions.csv, pooled over the pairs), Newcombe's 95 % interval for paired proportions, exact McNemar p; * below 5 % after Holm's correction over the table's comparisons. The pooled test compares these trained nets on these images: it leaves out how much a net varies with its training seed, which the per-run differences show.

Failed runs (1):
- `scale_factor/6` (representation.T=16 representation.sigma=relative data.fold=1 experiment=scale_factor data=synthetic): no metrics.json (the job raised or did not finish)
"""


def test_scale_factor_table_and_plot_from_fixture(tmp_path):
    """Folds 0 and 1 (20 images each, different per fold): T = 16 px right on 0-17 / 0-15; T = 4 px on 0-11 /
    2-15 → paired per fold, pooled: 8 only-T16 against 0, p = 2 / 2^8; T = 4 relative (fold 0 only) on 0-8, 18,
    19: 9 against 2; T = 16 relative on 1-17: 1 against 0, p = 1."""
    table = build_table("scale_factor", [FIXTURES / "scale_factor"])
    assert table.markdown() == EXPECTED_SCALE_FACTOR
    p_values = {(r["T"], r["sigma"]): r["vs_ref_p"] for r in table.records}
    assert p_values[(4, "pixels")] == 2 / 2**8 and p_values[(16, "relative")] == 1.0
    assert p_values[(16, "pixels")] is None
    png = plot_scale_factor([FIXTURES / "scale_factor"], tmp_path / "figure" / "scale_factor.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert matplotlib.image.imread(png).shape[0] > 100


def test_model_size_measures_and_tabulates(tmp_path):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[
            "experiment=model_size", "model=ggcnn2", "data.output_size=32", "latency.warmup=1",
            "latency.repeats=3", f"paths.output_dir={tmp_path / 'model_size' / '0'}"])
    metrics = measure(cfg)
    # GG-CNN2's published layer table, RGB-D input (weights + biases): conv 11x11 4->16, 3 x 5x5 16->16,
    # 5x5 16->32, 5x5 32->32, transposed 3x3 32->16 and 16->16, four 1x1 heads 16->1
    table = (4 * 16 * 121 + 16) + 3 * (16 * 16 * 25 + 16) + (16 * 32 * 25 + 32) + (32 * 32 * 25 + 32) \
        + (32 * 16 * 9 + 16) + (16 * 16 * 9 + 16) + 4 * (16 + 1)
    assert metrics["params"] == table
    assert metrics["latency_ms"] > 0 and metrics["latency"]["input_shape"] == [1, 4, 32, 32]
    saved = json.loads((tmp_path / "model_size" / "0" / "metrics.json").read_text())
    assert saved["params"] == metrics["params"]
    table = build_table("model_size", [tmp_path / "model_size"])
    # no .hydra/ here: the model name comes from metrics.json's class name
    assert table.rows[0][:2] == ["GGCNN2", f"{metrics['params'] / 1e3:.1f} k"]


def test_tables_cli_reports_a_missing_directory(tmp_path, capsys):
    assert main(["ablation", str(tmp_path / "absent")]) == 2
    assert "no such sweep directory" in capsys.readouterr().err


def test_real_figures_report_the_jacquard_depths_apart_and_count_each_scene_once():
    """The 23 shared Jacquard scenes scored with perfect and with stereo depth are two measurements of the same
    images: the table keeps them apart and counts 50 + 23 distinct real images, not 96 views."""
    from experiments.real_figures import distinct_real_images, markdown

    def cell(correct: int, n: int) -> dict:
        return {"correct": correct, "n": n}

    row = {"Cornell": cell(20, 50), "Jacquard perfect": cell(11, 23), "Jacquard stereo": cell(17, 23)}
    assert distinct_real_images(row) == 73
    assert distinct_real_images({"Jacquard stereo": cell(17, 23)}) == 23
    text = markdown({"a.ckpt": row})
    header = text.splitlines()[0]
    assert header == "| checkpoint | Cornell | Jacquard perfect | Jacquard stereo |"  # no pooled column
    assert "same 23 scenes" in text and "distinct real images: 73." in text and "96" not in text
    assert "same" not in markdown({"a.ckpt": {"Cornell": cell(20, 50)}})


@pytest.mark.parametrize("path", [Path(__file__).resolve().parents[1] / name
                                  for name in ("README.md", "docs/weights.md", "docs/data.md")], ids=lambda p: p.name)
def test_docs_do_not_pool_the_jacquard_depths_as_more_real_views(path):
    """50 Cornell images + 23 Jacquard scenes read with two depth files are 73 real images, not "96 views"."""
    assert not re.search(r"\b96 (?:shared )?real views\b|all 96 real\b", path.read_text()), path


def test_cornell_finetune_is_the_five_fold_arm_it_was_measured_as(tmp_path):
    """``experiment=cornell_finetune`` composes to the run that ``experiments.five_folds`` made of the measured
    ``rgbd_adapt`` arm (docs/results/rgbd-vs-depth.md), fold by fold: same data, model, trainer, start and seed."""
    from experiments import five_folds

    start = "./weights/effgrasp_lite-d.ckpt"  # what ${paths.root_dir}/weights/... resolves to from the checkout
    args = five_folds.parse_args(["--root", str(tmp_path), "--common", "data.depth_norm=table", "--arm", "rgbd_adapt",
                                  "data.modality=rgbd", f"init_from={start}", "init_input=adapt"])
    assert Path(start).is_file() or (CONF_DIR.parent / start).is_file()
    for fold in (0, 4):
        command = five_folds.train_command(args.arms["rgbd_adapt"], fold, args, tmp_path / "run")
        measured = compose_config("train", [o for o in command[3:] if not o.startswith(
            ("paths.output_dir=", "trainer.enable_", "~callbacks."))], tmp_path / "out")
        preset = compose_config("train", ["experiment=cornell_finetune", f"data.root={tmp_path}", f"data.fold={fold}"],
                                tmp_path / "out")
        measured, preset = (OmegaConf.to_container(c, resolve=True) for c in (measured, preset))
        for key in ("data", "model", "representation", "module", "trainer", "init_from", "init_input", "seed"):
            assert preset[key] == measured[key], (fold, key)
