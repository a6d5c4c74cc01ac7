"""The thin CLI: what the library functions receive, help texts, one-line errors."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from vswarm_train import cli, cli_label
from vswarm_train.boxes import BoxXYXY
from vswarm_train.detect import DetectResult
from vswarm_train.errors import SettingsError, VswarmError
from vswarm_train.evaluate import EvalReport
from vswarm_train.export import ExportResult
from vswarm_train.formats import write_yaml
from vswarm_train.label.config import Decision, LabelConfig
from vswarm_train.label.parallel import default_jobs
from vswarm_train.label.report import FlightResult
from vswarm_train.label.size_map import SizeMap
from vswarm_train.train import TrainResult

runner = CliRunner()


def test_help_lists_every_command():
    result = runner.invoke(cli.app, ["--help"])
    assert result.exit_code == 0
    for command in ("synth", "label", "dataset"):
        assert command in result.output
    run_help = runner.invoke(cli.app, ["label", "run", "--help"], env={"COLUMNS": "200"})
    assert (
        run_help.exit_code == 0 and "--settings" in run_help.output and "--set" in run_help.output
    )
    # a flag's help is its setting's, read from the field (written once)
    assert "Frames in the KNN background model (paper: 10)." in run_help.output
    listed = runner.invoke(cli.app, ["label", "settings"], env={"COLUMNS": "200"})
    assert listed.exit_code == 0
    for field in dataclasses.fields(LabelConfig):  # every setting, with its default and help
        line = next(row for row in listed.output.splitlines() if f" {field.name} " in row)
        assert repr(field.default) in line and field.metadata["help"][:30] in line


def test_label_passes_config_to_the_library(monkeypatch, tmp_path):
    seen = {}

    def fake_label_dataset(sources, out, cfg, **kwargs):
        seen.update(sources=sources, out=out, cfg=cfg, **kwargs)
        result = FlightResult("clip")
        result.decisions.append((3, 0.1, Decision("labelled", "", None)))
        result.frames_read = 4
        return [result]

    monkeypatch.setattr(cli_label, "label_dataset", fake_label_dataset)
    args = [
        "label",
        "a.mp4",
        "b.bag",
        "--out",
        str(tmp_path / "ds"),
        "--history",
        "25",
        "--set",
        "dist2_threshold=300",
        "--every",
        "2",
        "--val-flights",
        "b",
        "--topic",
        "/cam",
        "--overwrite",
    ]
    result = runner.invoke(cli.app, args)
    assert result.exit_code == 0, result.output
    assert seen["sources"] == [Path("a.mp4"), Path("b.bag")]
    assert seen["cfg"] == LabelConfig(history=25, dist2_threshold=300.0, every=2)
    assert seen["val_flights"] == ["b"] and seen["topic"] == "/cam" and seen["overwrite"] is True
    assert seen["background"] is False and seen["jobs"] == default_jobs()


def test_label_background_passes_and_counts_background_frames(monkeypatch, tmp_path):
    """`--background`: the library is told so; the table has a background column (3), and a
    run that wrote no background frame exits non-zero saying so."""
    seen = {}

    def fake_label_dataset(sources, out, cfg, **kwargs):
        seen.update(kwargs)
        result = FlightResult("birds", frames_read=30)
        result.decisions = [(k, 0.0, Decision("background", "", None)) for k in (0, 10, 20)]
        return [result]

    monkeypatch.setattr(cli_label, "label_dataset", fake_label_dataset)
    args = ["label", "birds.mp4", "--out", str(tmp_path), "--background", "--every", "10"]
    args += ["--jobs", "3"]
    result = CliRunner(env={"COLUMNS": "120"}).invoke(cli.app, args)
    assert result.exit_code == 0, result.output
    assert seen["background"] is True and seen["jobs"] == 3
    header = next(line for line in result.output.splitlines() if "background" in line)
    row = next(line for line in result.output.splitlines() if "birds" in line and "│" in line)
    cells = [c.strip() for c in row.split("│")[1:-1]]
    names = [c.strip() for c in header.split("┃")[1:-1]]
    assert cells[names.index("background")] == "3" and cells[names.index("labelled")] == "0"
    monkeypatch.setattr(cli_label, "label_dataset", lambda *a, **k: [FlightResult("x")])
    empty = runner.invoke(cli.app, ["label", "x.mp4", "--out", str(tmp_path), "--background"])
    assert empty.exit_code == 1 and "no frame was written" in empty.output


def test_missing_source_is_a_one_line_error(tmp_path):
    result = runner.invoke(cli.app, ["label", str(tmp_path / "nope.mp4"), "--out", str(tmp_path)])
    assert result.exit_code == 1
    assert "nope.mp4: no such file or folder" in result.output


def test_nothing_labelled_exits_non_zero(monkeypatch, tmp_path):
    monkeypatch.setattr(cli_label, "label_dataset", lambda *a, **k: [FlightResult("x")])
    result = runner.invoke(cli.app, ["label", "x.mp4", "--out", str(tmp_path)])
    assert result.exit_code == 1 and "no frame was labelled" in result.output


def test_label_summary_names_every_flight_and_reason(monkeypatch, tmp_path):
    """The end-of-run table once had a column per reason, which squeezed flight names to "V_…"
    in an 80-column terminal; now the reasons share a column, most frequent first."""
    flights = []
    for name, reasons in (("V_DRONE_010", ["no_blob", "no_blob", "too_small"]), ("b", [])):
        result = FlightResult(name, frames_read=len(reasons) + 1)
        result.decisions = [(0, 0.0, Decision("labelled", "", BoxXYXY(0, 0, 9, 9)))]
        result.decisions += [(i, 0.0, Decision("skipped", r, None)) for i, r in enumerate(reasons)]
        flights.append(result)
    monkeypatch.setattr(cli_label, "label_dataset", lambda *a, **k: flights)
    result = CliRunner(env={"COLUMNS": "80"}).invoke(
        cli.app, ["label", "x.mp4", "--out", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    rows = [line for line in result.output.splitlines() if "│" in line]
    assert any("V_DRONE_010" in r and "no_blob 2, too_small 1" in r for r in rows)
    assert any(r.split("│")[1].strip() == "total" and "no_blob 2" in r for r in rows)


def test_synth_then_compare(tmp_path):
    out = tmp_path / "flights"
    assert (
        runner.invoke(cli.app, ["synth", str(out), "--frames", "5", "--size", "320x240"]).exit_code
        == 0
    )
    truth = out / "flight_000" / "truth.json"
    again = runner.invoke(cli.app, ["synth", str(out), "--frames", "5"])
    assert again.exit_code == 1 and "exists already" in again.output
    result = runner.invoke(cli.app, ["dataset", "compare", str(tmp_path / "none"), str(truth)])
    assert result.exit_code == 1 and "no such file" in result.output


def test_every_label_setting_can_be_set(monkeypatch, tmp_path):
    """Each LabelConfig field, given as --set KEY=VALUE with a non-default value, reaches the
    library; a settings file comes first, --set after it, a flag last."""
    seen = {}
    monkeypatch.setattr(
        cli_label, "label_dataset", lambda s, o, cfg, **k: seen.update(cfg=cfg) or []
    )
    args = ["label", "a.mp4", "--out", str(tmp_path)]
    expected = {}
    for field in dataclasses.fields(LabelConfig):
        if field.type == "bool":
            value = not field.default
        elif field.type in ("int", "int | None"):
            value = 7
        else:  # valid, non-default values where 0.125 is not: a ratio >= 1, an area above min_area
            value = {"max_size_change": 1.25, "max_area": 0.5}.get(field.name, 0.125)
        args += ["--set", f"{field.name}={str(value).lower()}"]
        expected[field.name] = value
    runner.invoke(cli.app, args)
    assert dataclasses.asdict(seen["cfg"]) == pytest.approx(expected)
    file = tmp_path / "flight.yaml"
    LabelConfig(history=30, every=3, dilate_iterations=9).save(file)
    layered = [
        "--settings",
        str(file),
        "--set",
        "every=4",
        "--set",
        "history=40",
        "--history",
        "50",
    ]
    runner.invoke(cli.app, ["label", "a.mp4", "--out", str(tmp_path), *layered])
    assert seen["cfg"] == LabelConfig(history=50, every=4, dilate_iterations=9)
    bad = runner.invoke(cli.app, ["label", "a.mp4", "--out", str(tmp_path), "--set", "histroy=3"])
    assert bad.exit_code == 1 and "overrides: unknown label settings ['histroy']" in bad.output
    typo = runner.invoke(cli.app, ["label", "a.mp4", "--out", str(tmp_path), "--set", "every=x"])
    assert typo.exit_code == 1 and "every must be an integer, got 'x'" in typo.output


def test_bad_label_settings_are_one_line_errors(tmp_path):
    """--every 0 used to end in a ZeroDivisionError traceback; a shadow ratio above 1 ran on."""
    result = runner.invoke(
        cli.app,
        ["label", "a.mp4", "--out", str(tmp_path), "--every", "0", "--set", "shadow_threshold=2"],
    )
    assert result.exit_code == 1
    assert result.output.strip().splitlines() == [
        "error: labeller settings: every must be at least 1 (got 0); shadow_threshold must lie "
        "in (0, 1] (got 2.0)"
    ]
    assert not (tmp_path / "data.yaml").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "--data", "d.yaml", "--epochs", "0"], "epochs must be at least 1 (got 0)"),
        (["train", "--data", "d.yaml", "--img", "10"], "img must be a positive multiple of 32"),
        (
            ["train", "--data", "d.yaml", "--recipe", "paper", "--hyp-set", "lr0=-1"],
            "lr0 must be above 0 (got -1.0)",
        ),
        (
            ["train", "--data", "d.yaml", "--recipe", "short", "--hyp-set", "optimizer=adam"],
            "optimizer must be one of",
        ),
        (
            ["train", "--data", "d.yaml", "--recipe", "short", "--hyp-set", "near_cells=0.6"],
            "near_cells must be in [0, 0.5] (got 0.6)",
        ),
        (
            ["train", "--data", "d.yaml", "--recipe", "short", "--hyp-set", "box_loss=diou"],
            "box_loss must be one of ('giou', 'ciou')",
        ),
        (["eval", "--weights", "w.pt", "--data", "d.yaml", "--batch", "0"], "batch must be at"),
        (["eval", "--weights", "w.pt", "--data", "d.yaml", "--conf", "2"], "conf must lie in"),
        (["detect", "a.mp4", "--weights", "w.pt", "--conf", "-1"], "conf must lie in [0, 1]"),
        (["export", "--weights", "w.pt", "--batch", "0"], "batch must be at least 1 (got 0)"),
        (["synth", "out", "--frames", "0"], "frames must be at least 1 (got 0)"),
    ],
)
def test_settings_out_of_range_are_one_line_errors(args, message, tmp_path, monkeypatch):
    """Each used to end in a traceback (ZeroDivisionError, IndexError, a reshape error) or to
    run on with a meaningless threshold; now one line, exit 1, and nothing written."""
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(cli.app, args)
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_calibrate_on_a_real_clip(tmp_path):
    from tests.conftest import CLIPS

    real = CLIPS
    out = tmp_path / "map.yaml"
    result = runner.invoke(
        cli.app,
        [
            "label",
            "calibrate",
            str(real / "videos" / "V_DRONE_001.mp4"),
            "--reference",
            str(real / "yolo" / "V_DRONE_001"),
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "before" in result.output and "after" in result.output
    fit = SizeMap.load(out)
    assert fit.w_offset > 0  # hand boxes are looser than the moving pixels


def test_calibrate_fits_with_the_settings_the_flight_was_labelled_with(monkeypatch, tmp_path):
    """`label calibrate` once ran with defaults but for three options, whatever the flights were
    labelled with; --settings takes the file `vswarm label` writes beside each flight, and
    --set and the flags still override it."""
    used = LabelConfig(history=25, shadow_threshold=0.5, min_box_px=3.0)
    used.save(tmp_path / "flight.yaml")
    seen = {}

    def fake_calibrate_sources(sources, references, cfg, **kwargs):
        seen.update(sources=sources, references=references, cfg=cfg, **kwargs)
        raise VswarmError("stop here")

    monkeypatch.setattr(cli_label, "calibrate_sources", fake_calibrate_sources)
    args = ["label", "calibrate", "a.mp4", "--reference", "ref", "--out", str(tmp_path / "m")]
    args += ["--settings", str(tmp_path / "flight.yaml"), "--set", "dilate_iterations=7"]
    result = runner.invoke(cli.app, args)
    assert result.exit_code == 1 and "stop here" in result.output
    assert seen["cfg"] == dataclasses.replace(used, dilate_iterations=7)
    assert seen["sources"] == [Path("a.mp4")] and seen["references"] == [Path("ref")]
    (tmp_path / "bad.yaml").write_text("label_settings: {histroy: 3}\n")
    bad = runner.invoke(cli.app, [*args[:7], "--settings", str(tmp_path / "bad.yaml")])
    assert bad.exit_code == 1 and "unknown label settings ['histroy']" in bad.output


def test_calibrate_needs_one_reference_or_one_per_source(tmp_path):
    args = ["label", "calibrate", "a.mp4", "b.mp4", "c.mp4", "--out", str(tmp_path / "m")]
    result = runner.invoke(cli.app, [*args, "--reference", "r1", "--reference", "r2"])
    assert result.exit_code == 1
    assert "2 --reference for 3 sources: give 1 or one each" in result.output


def test_calibrate_reads_an_image_folder_at_the_frame_rate_it_was_labelled_at(
    monkeypatch, tmp_path
):
    """A folder of images has no frame rate of its own (the labeller assumes 30 frames/s unless
    `--fps`), and the labeller's windows are in seconds (priming, clutter), so `label calibrate`
    on a folder labelled with `--fps 10` must be told 10 too, or it fits on other raw boxes."""
    seen = {}

    def fake_calibrate_sources(sources, references, cfg, fps=None, **kwargs):
        seen["fps"] = fps
        raise VswarmError("stop here")

    monkeypatch.setattr(cli_label, "calibrate_sources", fake_calibrate_sources)
    args = ["label", "calibrate", "frames", "--reference", "ref", "--out", str(tmp_path / "m")]
    result = runner.invoke(cli.app, [*args, "--fps", "10"])
    assert result.exit_code == 1 and "stop here" in result.output
    assert seen["fps"] == 10.0
    runner.invoke(cli.app, args)
    assert seen["fps"] is None
    # the settings file `vswarm label` wrote beside the flight records the rate it labelled at
    LabelConfig().save(tmp_path / "flight.yaml", fps=10.0)
    runner.invoke(cli.app, [*args, "--settings", str(tmp_path / "flight.yaml")])
    assert seen["fps"] == 10.0
    runner.invoke(cli.app, [*args, "--settings", str(tmp_path / "flight.yaml"), "--fps", "15"])
    assert seen["fps"] == 15.0


def test_train_passes_config_and_hyp_overrides(monkeypatch, tmp_path):
    seen = {}

    def fake_train(config, hyp, *, log, on_batch):
        seen.update(config=config, hyp=hyp)
        return TrainResult(tmp_path / "run", {})

    monkeypatch.setattr(cli, "train_run", fake_train)
    args = ["train", "--data", "d.yaml", "--epochs", "5", "--batch", "16", "--img", "320"]
    args += [
        "--recipe",
        "paper",
        "--hyp-set",
        "lr0=0.005",
        "--hyp-set",
        "mosaic=false",
        "--name",
        "n",
        "--cache",
    ]
    result = runner.invoke(cli.app, args)
    assert result.exit_code == 0, result.output
    c, h = seen["config"], seen["hyp"]
    assert (c.data, c.epochs, c.batch, c.img, c.name, c.cache) == (
        Path("d.yaml"),
        5,
        16,
        320,
        "n",
        True,
    )
    assert h.lr0 == 0.005 and h.mosaic is False and h.momentum == 0.937


def test_train_resume_needs_only_the_run_folder(monkeypatch, tmp_path):
    """`vswarm train --resume RUN` (the README's command) once failed for want of --data; now
    the library receives the run's own settings from its args.yaml, and --device from the
    command line. Without --data or --resume it is a one-line error."""
    run = tmp_path / "run"
    run.mkdir()
    write_yaml(run / "args.yaml", {"data": "d.yaml", "epochs": 5, "batch": 16, "img": 320})
    seen = {}
    monkeypatch.setattr(
        cli, "train_run", lambda c, h, **k: seen.update(c=c, h=h) or TrainResult(run, {})
    )
    result = runner.invoke(cli.app, ["train", "--resume", str(run), "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert seen["h"] is None  # the run's own hyp.yaml, not hyperparameters the CLI made up
    c = seen["c"]
    assert (c.resume, c.data, c.epochs, c.batch, c.img, c.workers) == (
        run,
        Path("d.yaml"),
        5,
        16,
        320,
        1,
    )
    bare = runner.invoke(cli.app, ["train"])
    assert bare.exit_code == 1 and "data must be given unless resuming" in bare.output


def test_train_recipe_auto_counts_the_run(monkeypatch, tmp_path):
    """--recipe auto (the default): 8 training images x 5 epochs = 1 update of 64 images,
    scratch (short with --weights); the choice and its reason are printed. --recipe paper and
    --hyp FILE are taken as given; an unknown recipe is a one-line error."""
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 10, 0, FlightConfig(width=160, height=120))
    seen = {}
    monkeypatch.setattr(
        cli, "train_run", lambda c, h, **k: seen.update(h=h) or TrainResult(None, {})
    )
    args = ["train", "--data", str(data), "--epochs", "5"]
    result = runner.invoke(cli.app, args)
    assert result.exit_code == 0, result.output
    assert "recipe auto -> scratch: 8 images x 5 epochs = 1 updates" in result.output
    assert seen["h"].optimizer == "adamw" and seen["h"].copy_paste == 6
    weights = tmp_path / "start.pt"
    weights.write_bytes(b"")  # train_run is replaced: only --weights' presence counts here
    result = runner.invoke(cli.app, [*args, "--weights", str(weights)])
    assert "recipe auto -> short: 8 images x 5 epochs = 1 updates" in result.output, result.output
    assert seen["h"].nominal_batch == 8 and seen["h"].copy_paste == 2
    runner.invoke(cli.app, [*args, "--recipe", "paper"])
    assert seen["h"] == cli.Hyp()
    own = tmp_path / "own.yaml"
    write_yaml(own, {"lr0": 0.02})
    result = runner.invoke(cli.app, [*args, "--hyp", str(own)], env={"COLUMNS": "300"})
    assert seen["h"].lr0 == 0.02 and f"hyperparameters from {own}" in result.output
    bad = runner.invoke(cli.app, [*args, "--recipe", "long"])
    assert (
        bad.exit_code == 1
        and "recipe must be one of ('auto', 'paper', 'short', 'scratch')" in bad.output
    )


def test_train_settings_lists_every_hyperparameter_with_each_recipe():
    """`vswarm train settings`: a row per Hyp field with the paper's, short's and scratch's
    value and the field's help; `vswarm train --help` is the training options' help and names
    it."""
    result = runner.invoke(cli.app, ["train", "settings"], env={"COLUMNS": "400"})
    assert result.exit_code == 0, result.output
    rows = {
        line.split("│")[1].strip(): line
        for line in result.output.splitlines()
        if line.startswith("│")
    }
    assert set(rows) == {f.name for f in dataclasses.fields(cli.Hyp)}
    cells = [c.strip() for c in rows["copy_paste"].split("│")[2:5]]
    assert cells == ["0", "2", "6"]  # paper, short, scratch
    assert "objectness loss gain (paper: 64.3)" in rows["obj"]
    help_text = runner.invoke(cli.app, ["train", "--help"], env={"COLUMNS": "200"}).output
    assert "--hyp-set" in help_text and "vswarm train settings" in help_text


def test_train_unknown_hyperparameter_is_an_error():
    args = ["train", "--data", "d.yaml", "--recipe", "paper", "--hyp-set", "lr=1"]
    result = runner.invoke(cli.app, args)
    assert result.exit_code == 1 and "unknown hyperparameters ['lr']" in result.output


def test_train_end_to_end_through_the_cli(tmp_path, monkeypatch):
    """Not mocked: the real command on a tiny synthetic set, one epoch (it once broke on
    copying the console it logs to)."""
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 6, 0, FlightConfig(width=160, height=120))
    monkeypatch.chdir(tmp_path)
    args = ["train", "--data", str(data), "--epochs", "1", "--batch", "4", "--img", "96"]
    result = runner.invoke(cli.app, [*args, "--workers", "0", "--name", "t"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "runs" / "train" / "t" / "results.csv").exists()


def test_export_passes_its_options(monkeypatch, tmp_path):
    seen = {}

    def fake_export(w, c, e, *, log):
        seen.update(w=w, c=c, e=e)
        return ExportResult(tmp_path / "x", {})

    monkeypatch.setattr(cli, "run_export", fake_export)
    result = runner.invoke(
        cli.app,
        [
            "export",
            "--weights",
            "best.pt",
            "--formats",
            "vswarm,onnx",
            "--img",
            "320x256",
            "--opset",
            "13",
            "--half",
            "--conf",
            "0.3",
            "--name",
            "x",
        ],
    )
    assert result.exit_code == 0, result.output
    e = seen["e"]
    assert e.confidence == 0.3
    assert seen["w"] == Path("best.pt") and e.formats == ("vswarm", "onnx")
    assert (e.width, e.height, e.opset, e.half, e.name) == (320, 256, 13, True, "x")
    bad = runner.invoke(cli.app, ["export", "--weights", "best.pt", "--formats", "tflite"])
    assert bad.exit_code == 1 and "unknown format 'tflite'" in bad.output
    # 240 rows give a 15-row stride-16 map that the upsampled 8-row stride-32 map cannot join
    odd = runner.invoke(cli.app, ["export", "--weights", "best.pt", "--img", "320x240"])
    assert odd.exit_code == 1
    assert "height must be a positive multiple of 32 px (got 240)" in odd.output


def test_eval_passes_its_options(monkeypatch, tmp_path):
    seen = {}
    result_row = {"AP50": 0.5, "AP50-95": 0.25, "P": 0.9, "R": 0.8, "F1": 0.85, "images": 3}
    result_row |= {"boxes": 4, "split": "test", "input": "416x320", "runtime": "onnxruntime"}
    result_row |= {"device": "cpu", "conf": 0.01, "nms_iou": 0.6}
    result_row["deploy"] = {"confidence": 0.5, "nms_iou": 0.6}
    result_row["best_f1"] = {"confidence": 0.37, "P": 0.88, "R": 0.86, "F1": 0.87}
    sweep = {"size": "320x240", "AP50": 0.4, "median_ms": 80.0, "p90_ms": 90.0}
    result_row["sizes"] = [sweep | {"images_per_s": 50.0}]
    result_row["recommended"] = {"confidence": 0.42, "source": "best F1", "P": 0.77, "R": 0.66}
    result_row["recommended"]["F1"] = 0.71
    at = {"recommended": 0.42, "deploy": 0.5, "best_f1": 0.37}
    rates = {"recommended": 0.0125, "deploy": 0.01, "best_f1": 0.02}
    result_row["negatives"] = {
        "folder": "neg",
        "frames": 80,
        "videos_every": 5,
        "false_positives_per_frame": {
            k: {"confidence": at[k], "rate": rates[k], "still": rates[k] / 2} for k in at
        },
        "warnings": ["neg/b.png: cannot decode the image: skipped"],
        "within": {"max_false_positives": 0.005, "confidence": 0.81, "rate": 0.0042},
        "curve_plot": "negatives_curve.png",
    }
    result_row["negatives"]["within"] |= {"P": 0.97, "R": 0.31, "F1": 0.47}
    result_row["misses"] = {"confidence": 0.42, "boxes": 4, "found": 1, "off": 1, "below": 1}
    result_row["misses"] |= {"missed": 1, "side_ratio": 1.25}

    def fake(weights, data, cfg, ecfg, *, on_batch):
        seen.update(weights=weights, data=data, ecfg=ecfg)
        return EvalReport(tmp_path, result_row)

    monkeypatch.setattr(cli, "run_eval", fake)
    args = ["eval", "--weights", "w.onnx", "--data", "d.yaml", "--img", "416x320"]
    args += ["--sizes", "320x240,640x480", "--split", "test", "--conf", "0.01"]
    args += ["--device", "cuda:1", "--runtime", "onnxruntime"]
    args += ["--negatives", "neg", "--negatives-every", "5", "--max-false-positives", "0.005"]
    result = runner.invoke(cli.app, args, env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    e = seen["ecfg"]
    assert "best F1 0.870 at confidence 0.37" in result.output
    assert seen["weights"] == Path("w.onnx") and (e.width, e.height, e.split) == (416, 320, "test")
    assert e.sizes == ((320, 240), (640, 480)) and e.conf == 0.01
    assert (e.device, e.runtime) == ("cuda:1", "onnxruntime")
    assert (e.negatives, e.negatives_every, e.max_false_positives) == (Path("neg"), 5, 0.005)
    # the terminal tables: the metrics row, the operating points, one row per swept size
    assert "0.5000" in result.output and "0.850" in result.output
    recommended = next(line for line in result.output.splitlines() if "recommended" in line)
    assert "0.42" in recommended and "0.770" in recommended and "0.0125" in recommended
    assert "still)" in recommended
    within = next(line for line in result.output.splitlines() if "least within" in line)
    assert "0.81" in within and "0.310" in within and "0.0042" in within
    misses = "of 4 drones at confidence 0.42: 1 found, 1 seen with a box drawn otherwise (IoU"
    assert misses in result.output and "median 1.25), 1 found only below it, 1 not" in result.output
    assert "negatives_curve.png" in result.output.splitlines()[-1]
    assert "warning: neg/b.png: cannot decode the image: skipped" in result.output
    assert "320x240" in result.output and "80.0" in result.output


def test_detect_passes_its_options(monkeypatch, tmp_path):
    from vswarm_train.detect import SourceSummary

    seen = {}

    def fake(sources, weights, cfg, dcfg, *, source_names, on_frames, on_warning):
        seen.update(sources=sources, weights=weights, dcfg=dcfg, names=source_names)
        summary = SourceSummary("clip", frames=8, detections=3, seconds=2.0)
        return DetectResult(tmp_path, [summary], (320, 240))

    monkeypatch.setattr(cli, "run_detect", fake)
    args = ["detect", "a.mp4", "frames/", "--weights", "best.onnx", "--conf", "0.4"]
    args += ["--img", "320x240", "--batch", "2", "--runtime", "onnxruntime", "--topic", "/cam"]
    args += ["--out", str(tmp_path / "out"), "--no-save-media", "--show-fps"]
    args += ["--source-name", "left", "--source-name", "right"]
    result = runner.invoke(cli.app, args)
    assert result.exit_code == 0, result.output
    d = seen["dcfg"]
    assert seen["sources"] == [Path("a.mp4"), Path("frames")] and seen["weights"] == Path(
        "best.onnx"
    )
    assert (d.conf, d.width, d.height, d.batch, d.runtime, d.topic) == (
        0.4,
        320,
        240,
        2,
        "onnxruntime",
        "/cam",
    )
    assert (d.project, d.name, d.save_media) == (tmp_path, "out", False)
    assert seen["names"] == ["left", "right"]
    assert "4.0 frames/s" in result.output  # 8 frames in 2 s, from --show-fps


def test_img_is_a_long_side_or_a_size_in_every_command(monkeypatch, tmp_path):
    """`--img N` is the long side everywhere: eval, detect and export pass it on for the
    library to fit to the data's aspect; train trains at it; `--img WxH` is that size (train
    takes its long side and says so). Anything else is a one-line error naming both forms."""
    from vswarm_train.detect import SourceSummary

    seen = {}

    def fake_eval(weights, data, cfg, ecfg, *, on_batch):
        seen["eval"] = ecfg
        raise SettingsError("stop here")

    def fake_detect(sources, weights, cfg, dcfg, **kwargs):
        seen["detect"] = dcfg
        return DetectResult(tmp_path, [SourceSummary("clip", frames=1)], (416, 320))

    def fake_export(weights, cfg, ecfg, *, log):
        seen["export"] = ecfg
        return ExportResult(tmp_path, {})

    def fake_train(config, hyp, *, log, on_batch):
        seen["train"] = config
        return TrainResult(tmp_path, {})

    for name, fake in (
        ("run_eval", fake_eval),
        ("run_detect", fake_detect),
        ("run_export", fake_export),
        ("train_run", fake_train),
    ):
        monkeypatch.setattr(cli, name, fake)
    runner.invoke(cli.app, ["eval", "--weights", "w.pt", "--data", "d.yaml", "--img", "416"])
    assert seen["eval"].long_side == 416
    out = runner.invoke(cli.app, ["detect", "a.mp4", "--weights", "w.pt", "--img", "416"])
    assert seen["detect"].long_side == 416 and "input 416x320" in out.output
    runner.invoke(cli.app, ["export", "--weights", "w.pt", "--img", "512"])
    assert seen["export"].long_side == 512
    args = ["train", "--data", "d.yaml", "--recipe", "paper", "--img", "416x320"]
    out = runner.invoke(cli.app, args)
    assert seen["train"].img == 416 and "--img 416x320: training at 416" in out.output
    bad = runner.invoke(cli.app, ["eval", "--weights", "w.pt", "--data", "d.yaml", "--img", "big"])
    assert bad.exit_code != 0 and "neither N nor WIDTHxHEIGHT" in bad.output


def test_detect_bad_source_is_one_line(tmp_path):
    result = runner.invoke(cli.app, ["detect", str(tmp_path / "gone.mp4"), "--weights", "w.pt"])
    assert result.exit_code == 1
    assert "gone.mp4: no such file or folder" in result.output and "Traceback" not in result.output


def test_an_undecodable_video_is_one_line_on_stderr(tmp_path):
    """FFmpeg, inside OpenCV, wrote its own "[mov,mp4,...] moov atom not found" to the process's
    stderr before our error line, beyond what CliRunner sees: run the real command."""
    import subprocess
    import sys

    video = tmp_path / "broken.mp4"
    video.write_bytes(b"not a video\n")
    env = {k: v for k, v in os.environ.items() if k != "OPENCV_FFMPEG_LOGLEVEL"}
    done = subprocess.run(
        [sys.executable, "-m", "vswarm_train", "label", str(video), "--out", str(tmp_path / "d")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [
        f"error: {video}: cannot open as a video (unknown format or corrupt)"
    ]


def test_train_background_share_reaches_the_run_and_the_recipe_count(
    monkeypatch, three_drones_and_a_background
):
    """`--background-share 0.5` on 3 drone frames and 1 background: the library receives
    0.5, and --recipe auto counts the 6 images an epoch then shows (the background 3 times)."""
    seen = {}
    monkeypatch.setattr(
        cli, "train_run", lambda c, h, **k: seen.update(c=c) or TrainResult(None, {})
    )
    args = ["train", "--data", str(three_drones_and_a_background), "--epochs", "5"]
    result = runner.invoke(cli.app, [*args, "--background-share", "0.5"])
    assert result.exit_code == 0, result.output
    assert seen["c"].background_share == 0.5
    assert "recipe auto -> scratch: 6 images x 5 epochs" in result.output
    result = runner.invoke(cli.app, args)
    assert seen["c"].background_share == 0.0
    assert "recipe auto -> scratch: 4 images x 5 epochs" in result.output
