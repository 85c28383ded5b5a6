"""One-pass evaluation: OPE figures worked by hand, the runner, the suites, the plots, mtt-eval
end to end, and the generator's UAV conditions that the suite uses."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from broken_videos import truncated_avi

from mtt_runtime.errors import InputError
from mtt_runtime.evaluation import plots
from mtt_runtime.evaluation.datasets import Dataset, Sequence, load_dataset
from mtt_runtime.evaluation.ope import (
    average,
    evaluate,
    load_results,
    markdown_table,
    sequence_curves,
)
from mtt_runtime.evaluation.runner import SequenceRun, run_dataset, track_sequence
from mtt_runtime.evaluation.scoring import (
    NORM_PRECISION_THRESHOLDS,
    PRECISION_THRESHOLDS,
    SUCCESS_THRESHOLDS,
    center_errors,
    ious,
    normalized_center_errors,
    precision_at,
)
from mtt_runtime.evaluation.suite import SUITES, ensure_suite
from mtt_runtime.frontends.video import read_boxes
from mtt_runtime.synthetic.clips import (
    ASPECT_RATIO_CHANGE,
    FULL_OCCLUSION,
    LOW_RESOLUTION,
    MOTION_BLUR,
    OUT_OF_VIEW,
    ClipSpec,
    generate_clip,
    write_otb_sequence,
    write_video,
)

NAN = [math.nan] * 4

# -- the hand-worked example ----------------------------------------------------------------
#
# Ground truth 10x10 at the origin: centre (0 + 9/2, 0 + 9/2) = (4.5, 4.5), area 100.
# Centre of a box = (x + (w-1)/2, y + (h-1)/2); normalised error = ||(dx / gt_w, dy / gt_h)||.
G = [0.0, 0.0, 10.0, 10.0]
SEQ_A_GT = [G, G, NAN, [0.0, 0.0, 0.0, 10.0], G, G, G]
SEQ_A_PRED = [
    # f0: the init box. Error 0, normalised 0, IoU 1.
    [0.0, 0.0, 10.0, 10.0],
    # f1: 5 px right. Centre (9.5, 4.5): error 5, normalised 5/10 = 0.5.
    #     Overlap x [5, 10) * y [0, 10) = 50, union 150: IoU 1/3.
    [5.0, 0.0, 10.0, 10.0],
    # f2: ground truth NaN (target absent): not scored, whatever the prediction.
    [0.0, 0.0, 10.0, 10.0],
    # f3: ground truth of zero width: not scored either.
    [300.0, 300.0, 10.0, 10.0],
    # f4: 6 px wider. Centre (7.5, 4.5): error 3, normalised 0.3. Overlap 100 (all of gt),
    #     union 160: IoU 0.625.
    [0.0, 0.0, 16.0, 10.0],
    # f5: moved (3, 4). Centre (7.5, 8.5): error sqrt(9 + 16) = 5, normalised
    #     sqrt(0.09 + 0.16) = 0.5. Overlap x [3, 10) * y [4, 10) = 7 * 6 = 42, union
    #     200 - 42 = 158: IoU 42/158 = 0.2658.
    [3.0, 4.0, 10.0, 10.0],
    # f6: far right. Centre (34.5, 4.5): error 30, normalised 3. IoU 0.
    [30.0, 0.0, 10.0, 10.0],
]
A_ERRORS = [0.0, 5.0, math.nan, math.nan, 3.0, 5.0, 30.0]
A_NORM = [0.0, 0.5, math.nan, math.nan, 0.3, 0.5, 3.0]
A_IOUS = [1.0, 1 / 3, math.nan, math.nan, 0.625, 42 / 158, 0.0]
# Five scored frames (f0, f1, f4, f5, f6).
# Precision at 20 px: errors 0, 5, 3, 5 are <= 20, 30 is not -> 4/5.
A_PRECISION = 0.8
# Precision plot: t = 0..2 -> {0} 1/5; t = 3, 4 -> {0, 3} 2/5; t = 5..29 -> 4/5; 30..50 -> 1.
A_PRECISION_CURVE = [0.2] * 3 + [0.4] * 2 + [0.8] * 25 + [1.0] * 21
# Normalised precision at 0.2: only f0 (0) -> 1/5. Below 0.3 -> 1/5; from 0.31 to 0.49 -> f0, f4.
A_NORM_PRECISION = 0.2
# Success rate at t = share of IoUs > t among 1, 1/3, 0.625, 0.2658, 0:
#   t = 0.00 ... 0.25 (6 thresholds): all but f6     -> 4/5
#   t = 0.30          (1)           : 1, 1/3, 0.625  -> 3/5
#   t = 0.35 ... 0.60 (6)           : 1, 0.625       -> 2/5
#   t = 0.65 ... 0.95 (7)           : 1              -> 1/5
#   t = 1.00          (1)           : none           -> 0
A_SUCCESS_CURVE = [0.8] * 6 + [0.6] + [0.4] * 6 + [0.2] * 7 + [0.0]
# AUC = (6*4 + 1*3 + 6*2 + 7*1 + 0) / (5 * 21) = 46/105.
A_AUC = 46 / 105

# Sequence B: a perfect init frame, then the target absent. One scored frame, IoU 1 (> every
# threshold but 1): precision 1, normalised precision 1, AUC 20/21.
SEQ_B_GT = [[10.0, 10.0, 20.0, 20.0], NAN]
SEQ_B_PRED = [[10.0, 10.0, 20.0, 20.0], [0.0, 0.0, 5.0, 5.0]]
B_AUC = 20 / 21
# Over A and B, each sequence weighs the same:
#   precision (0.8 + 1) / 2 = 0.9; normalised (0.2 + 1) / 2 = 0.6;
#   AUC (46/105 + 100/105) / 2 = 73/105.
OVERALL = {"precision": 0.9, "norm_precision": 0.6, "success_auc": 73 / 105}


def test_per_frame_quantities_by_hand() -> None:
    np.testing.assert_allclose(center_errors(SEQ_A_PRED, SEQ_A_GT), A_ERRORS, atol=1e-12)
    np.testing.assert_allclose(normalized_center_errors(SEQ_A_PRED, SEQ_A_GT), A_NORM,
                               atol=1e-12)
    np.testing.assert_allclose(ious(SEQ_A_PRED, SEQ_A_GT), A_IOUS, atol=1e-12)


def test_sequence_curves_by_hand() -> None:
    curves = sequence_curves(SEQ_A_PRED, SEQ_A_GT)
    assert curves.frames == 5
    assert len(PRECISION_THRESHOLDS) == 51 and PRECISION_THRESHOLDS[-1] == 50
    assert len(SUCCESS_THRESHOLDS) == 21
    np.testing.assert_allclose(curves.precision, A_PRECISION_CURVE)
    np.testing.assert_allclose(curves.success, A_SUCCESS_CURVE)
    below, above = NORM_PRECISION_THRESHOLDS < 0.295, (NORM_PRECISION_THRESHOLDS > 0.305) & (
        NORM_PRECISION_THRESHOLDS < 0.495
    )
    np.testing.assert_allclose(curves.norm_precision[below], 0.2)
    np.testing.assert_allclose(curves.norm_precision[above], 0.4)
    assert curves.scores() == {
        "precision": pytest.approx(A_PRECISION),
        "norm_precision": pytest.approx(A_NORM_PRECISION),
        "success_auc": pytest.approx(A_AUC),
    }
    # The score at 20 px is scoring.precision_at's.
    assert curves.precision_score == precision_at(center_errors(SEQ_A_PRED, SEQ_A_GT))


def _write_boxes(path: Path, boxes: list[list[float]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(",".join("NaN" if math.isnan(v) else f"{v:g}" for v in b) + "\n"
                            for b in boxes))
    return path


def _hand_dataset(tmp_path: Path) -> Dataset:
    a = _write_boxes(tmp_path / "gt" / "A.txt", SEQ_A_GT)
    b = _write_boxes(tmp_path / "gt" / "B.txt", SEQ_B_GT)
    return Dataset(
        tmp_path,
        "otb",
        "hand",
        (
            Sequence("A", tmp_path, a, 7, ("Fast Motion",)),
            Sequence("B", tmp_path, b, 2, ("Fast Motion", "Low Resolution")),
        ),
    )


def test_overall_and_attributes_by_hand(tmp_path: Path) -> None:
    result = evaluate("T", _hand_dataset(tmp_path), {"A": SEQ_A_PRED, "B": SEQ_B_PRED})
    assert result.sequences["B"].success_auc == pytest.approx(B_AUC)
    assert result.overall.scores() == {k: pytest.approx(v) for k, v in OVERALL.items()}
    assert result.overall.sequences == 2 and result.overall.frames == 6
    assert result.attributes["Fast Motion"].scores() == result.overall.scores()
    assert result.attributes["Low Resolution"].success_auc == pytest.approx(B_AUC)
    document = result.to_json()
    assert set(document["overall"]) >= {"precision", "norm_precision", "success_auc"}
    assert document["sequences"]["A"]["success_auc"] == pytest.approx(A_AUC, abs=1e-6)
    json.dumps(document, allow_nan=False)  # valid JSON: no NaN anywhere


def test_sequence_without_scored_frame_is_left_out_of_the_average() -> None:
    empty = sequence_curves([G, G], [G, NAN])
    empty = replace(empty, frames=0)  # as a sequence whose every gt row is absent
    a = sequence_curves(SEQ_A_PRED, SEQ_A_GT)
    assert average([a, empty]).scores() == pytest.approx(a.scores())
    assert average([empty]).sequences == 0
    assert math.isnan(average([]).success_auc)


def test_results_must_match_the_ground_truth(tmp_path: Path) -> None:
    data = _hand_dataset(tmp_path)
    with pytest.raises(InputError, match="no result for sequence B"):
        evaluate("T", data, {"A": SEQ_A_PRED})
    with pytest.raises(InputError, match="3 result boxes for 2 frames"):
        evaluate("T", data, {"A": SEQ_A_PRED, "B": [*SEQ_B_PRED, G]})
    _write_boxes(tmp_path / "res" / "A.txt", SEQ_A_PRED)
    with pytest.raises(InputError, match="no result file B.txt"):
        load_results(tmp_path / "res", data)


# -- plots ------------------------------------------------------------------------------------


def test_plot_legends_carry_the_scores_as_in_the_paper(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    data = _hand_dataset(tmp_path)
    ours = evaluate("MT-Track", data, {"A": SEQ_A_PRED, "B": SEQ_B_PRED})
    perfect = evaluate("Oracle", data, {"A": SEQ_A_GT, "B": SEQ_B_GT})
    figure = plots.ope_figure("success", [("MT-Track", ours.overall),
                                          ("Oracle", perfect.overall)], "DTB70")
    axes = figure.axes[0]
    labels = [t.get_text() for t in axes.get_legend().get_texts()]
    # Best first, the score in brackets before the name.
    assert labels == ["[0.952] Oracle", f"[{73 / 105:.3f}] MT-Track"]
    assert axes.get_title() == "Success plots of OPE on DTB70"
    assert axes.get_xlabel() == "Overlap threshold" and axes.get_ylabel() == "Success rate"
    figure = plots.ope_figure("precision", [("MT-Track", ours.overall)], "DTB70")
    assert [t.get_text() for t in figure.axes[0].get_legend().get_texts()] == ["[0.900] MT-Track"]
    assert figure.axes[0].get_title() == "Precision plots of OPE on DTB70"


def test_missing_matplotlib_gives_a_one_line_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    hint = plots.missing_hint()
    assert hint is not None and "\n" not in hint and "mtt[eval]" in hint


def test_mtt_eval_runs_without_torch_and_without_matplotlib(
    small_model_dir: Path, tmp_path: Path
) -> None:
    # The evaluation is part of the torch-free runtime; the plots are optional.
    suite = ensure_suite("tiny", tmp_path / "cache")
    script = textwrap.dedent(f"""
        import importlib.abc, sys

        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("torch", "mtt_export", "thop", "matplotlib"):
                    raise ImportError("blocked: " + name)
                return None

        sys.meta_path.insert(0, Block())
        from mtt_runtime.evaluation.cli import eval_main
        try:
            eval_main([{str(suite)!r}, "--model", {str(small_model_dir)!r}, "--workers", "1",
                       "--out", {str(tmp_path / "out")!r}, "--quiet"])
        except SystemExit as exit:
            assert exit.code in (0, None), exit.code
        assert not any(m.split(".")[0] in ("torch", "mtt_export", "matplotlib")
                       for m in sys.modules)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    hints = [line for line in done.stderr.splitlines() if "matplotlib is not installed" in line]
    assert len(hints) == 1
    assert (tmp_path / "out" / "summary.json").is_file()
    assert not (tmp_path / "out" / "success.png").exists()


def test_markdown_table_ranks_by_success() -> None:
    from mtt_runtime.evaluation.ope import TrackerEvaluation

    good = sequence_curves(SEQ_B_PRED, SEQ_B_GT)
    bad = sequence_curves(SEQ_A_PRED, SEQ_A_GT)
    table = markdown_table(
        [TrackerEvaluation("Slow", {"B": bad}, bad, {}, fps=2.5),
         TrackerEvaluation("Fast", {"B": good}, good, {}, fps=None)],
        "t",
    )
    rows = [line for line in table.splitlines() if line.startswith("| Fast") or
            line.startswith("| Slow")]
    assert rows[0].startswith("| Fast") and rows[0].endswith("| - | 1 |")
    assert "| 2.5 |" in rows[1]


# -- runner -----------------------------------------------------------------------------------


class _Echo:
    """A fake tracker that returns its init box shifted by one px per frame."""

    def __init__(self) -> None:
        self.box = (0.0, 0.0, 1.0, 1.0)

    def init(self, frame: np.ndarray, box: tuple[float, float, float, float]) -> None:
        self.box = box

    def update(self, frame: np.ndarray) -> tuple[float, float, float, float]:
        x, y, w, h = self.box
        self.box = (x + 1.0, y, w, h)
        return self.box


class _EchoFactory:
    name = "Echo"

    def __call__(self) -> _Echo:
        return _Echo()


def test_runner_writes_pysot_results_in_process(tmp_path: Path) -> None:
    data = load_dataset(ensure_suite("tiny", tmp_path / "cache"))
    progress = tmp_path / "progress.txt"
    with progress.open("w") as stream:
        runs = run_dataset(data, _EchoFactory(), tmp_path / "res", workers=1, progress=stream)
    for seq in data.sequences:
        lines = (tmp_path / "res" / f"{seq.name}.txt").read_text().splitlines()
        gt = seq.ground_truth()
        assert len(lines) == len(gt) == 5
        first = [float(v) for v in lines[0].split(",")]
        np.testing.assert_allclose(first, gt[0], atol=1e-4)  # the init box comes first
        last = [float(v) for v in lines[-1].split(",")]
        assert last[0] == pytest.approx(gt[0][0] + 4, abs=1e-4)
        assert runs[seq.name].tracked == 4
    assert "2/2 sequences" in progress.read_text() and "10/10 frames" in progress.read_text()


def test_truncated_source_holds_the_last_box(tmp_path: Path) -> None:
    seq_dir = ensure_suite("tiny", tmp_path / "cache") / "tiny_a"
    gt = seq_dir / "groundtruth_rect.txt"
    longer = tmp_path / "gt7.txt"
    longer.write_text(gt.read_text() + "1,1,5,5\n1,1,5,5\n")  # 7 rows for 5 frames
    run = track_sequence(_Echo(), Sequence("a", seq_dir / "img", longer, 7))
    assert isinstance(run, SequenceRun) and run.boxes.shape == (7, 4) and run.bad_frames == 2
    np.testing.assert_array_equal(run.boxes[5], run.boxes[4])


def test_runner_goes_on_past_a_sequence_it_cannot_track(tmp_path: Path) -> None:
    data = load_dataset(ensure_suite("tiny", tmp_path / "cache"))
    text = tmp_path / "notes.mp4"
    text.write_text("not a video\n" * 20)
    broken = Sequence("broken", text, data.sequences[0].gt_path, data.sequences[0].frames)
    data = replace(data, sequences=(data.sequences[0], broken, data.sequences[1]))
    runs = run_dataset(data, _EchoFactory(), tmp_path / "res", workers=1, progress=False)
    assert set(runs) == {data.sequences[0].name, data.sequences[2].name}
    assert set(runs.skipped) == {"broken"}
    assert "not a video OpenCV can read" in runs.skipped["broken"]
    assert sorted(p.stem for p in (tmp_path / "res").iterdir()) == sorted(runs)


def test_mtt_eval_skips_what_it_cannot_read_and_scores_the_rest(small_model_dir: Path,
                                                               tmp_path: Path) -> None:
    from click.testing import CliRunner

    from mtt_runtime.evaluation.cli import eval_main

    clip = generate_clip(ClipSpec(frames=6, width=96, height=72, target_size=(20, 16), seed=4))
    root = tmp_path / "videos"
    root.mkdir()
    gt = "".join(",".join(f"{v:.3f}" for v in b) + "\n" for b in clip.boxes)
    write_video(clip, root / "good.avi")
    truncated_avi(clip, root / "cut.avi", keep=3)
    (root / "text.mp4").write_text("not a video\n" * 20)
    write_video(clip, root / "nogt.avi")
    (root / "nogt.avi.gt.txt").write_bytes(b"\x00\xff" * 50)
    for name in ("good.avi", "cut.avi", "text.mp4"):
        (root / f"{name}.gt.txt").write_text(gt)
    out = tmp_path / "out"
    result = CliRunner().invoke(eval_main, [str(root), "--model", str(small_model_dir),
                                            "--out", str(out), "--workers", "1", "--no-plots",
                                            "--quiet"])
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.stderr.splitlines() if "warning:" in line]
    assert len(warnings) == 3, warnings
    assert any("sequence nogt skipped" in w and "not a text file" in w for w in warnings)
    assert any("sequence text skipped" in w and "not a video OpenCV can read" in w
               for w in warnings)
    assert any("sequence cut: 3 of 6 frames could not be decoded" in w for w in warnings)
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["sequences"]) == {"good", "cut"}
    assert set(summary["skipped"]) == {"nogt", "text"}
    assert summary["bad_frames"] == {"cut": 3} and summary["protocol"] == "got10k"
    assert sorted(p.name for p in (out / "results").iterdir()) == ["cut.txt", "good.txt",
                                                                    "presence"]
    # MT-Track's decision and presence score per frame, beside the boxes.
    assert sorted(p.name for p in (out / "results" / "presence").iterdir()) == ["cut.txt",
                                                                                 "good.txt"]
    cut = read_boxes(out / "results" / "cut.txt")
    assert len(cut) == 6 and (cut[3:] == cut[2]).all()


def test_mtt_eval_protocol_reaches_the_scores(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from mtt_runtime.evaluation.cli import eval_main

    dataset = tmp_path / "seq"
    write_otb_sequence(generate_clip(ClipSpec(frames=4, width=64, height=48,
                                              target_size=(16, 12))), dataset)
    truth = (dataset / "groundtruth_rect.txt").read_text().splitlines()
    truth[2] = "NaN,NaN,NaN,NaN"  # the target absent on frame 2
    (dataset / "groundtruth_rect.txt").write_text("\n".join(truth) + "\n")
    results = tmp_path / "results"
    results.mkdir()
    (results / "seq.txt").write_text("\n".join(truth) + "\n")  # the truth itself
    scores = {}
    for protocol in ("got10k", "pysot"):
        out = tmp_path / protocol
        result = CliRunner().invoke(eval_main, [str(dataset), "--no-track", "--no-plots",
                                                "--out", str(out), "--compare",
                                                f"Oracle={results}", "--protocol", protocol])
        assert result.exit_code == 0, result.output
        summary = json.loads((out / "summary.json").read_text())
        assert summary["protocol"] == protocol
        scores[protocol] = summary["overall"]
    # got10k leaves frame 2 out: a perfect 20/21 on 3 frames. pysot counts it: a miss for
    # success (3 of 4 frames pass t < 1), a hit for precision.
    assert scores["got10k"]["frames"] == 3 and scores["pysot"]["frames"] == 4
    assert scores["got10k"]["success_auc"] == pytest.approx(20 / 21, abs=1e-6)
    assert scores["pysot"]["success_auc"] == pytest.approx(20 * 0.75 / 21, abs=1e-6)
    assert scores["got10k"]["precision"] == scores["pysot"]["precision"] == 1.0
    assert "pysot protocol" in (tmp_path / "pysot" / "table.md").read_text()


# -- suites -----------------------------------------------------------------------------------


def test_suite_is_made_once_and_deterministic(tmp_path: Path) -> None:
    first = ensure_suite("tiny", tmp_path / "one")
    stamp = (first / "tiny_a" / "groundtruth_rect.txt").stat().st_mtime_ns
    assert ensure_suite("tiny", tmp_path / "one") == first  # cached, not rendered again
    assert (first / "tiny_a" / "groundtruth_rect.txt").stat().st_mtime_ns == stamp
    second = ensure_suite("tiny", tmp_path / "two")
    for name in ("tiny_a", "tiny_b"):
        for file in ("groundtruth_rect.txt", "attributes.txt", "img/0003.jpg"):
            assert (first / name / file).read_bytes() == (second / name / file).read_bytes()
    tiny_b = load_dataset(first).by_name()["tiny_b"]
    assert OUT_OF_VIEW in tiny_b.attributes and np.isnan(tiny_b.ground_truth()).any()
    with pytest.raises(InputError, match="unknown suite"):
        ensure_suite("vot", tmp_path)


def test_benchmark_suite_covers_the_papers_attributes() -> None:
    # Attributes from the specs alone (rendering all 12 x 120 frames here would be slow):
    # the spec fields that switch each condition on.
    specs = [e.spec for e in SUITES["uav"]]
    assert len({e.name for e in SUITES["uav"]}) == len(specs) == 12
    assert len({s.seed for s in specs}) == len(specs)
    assert any(s.full_occlusion for s in specs) and any(s.out_of_view for s in specs)
    assert any(s.motion_blur > 0 for s in specs) and any(s.aspect_change for s in specs)
    assert any(s.downscale > 1 for s in specs) and any(s.distractor for s in specs)
    assert min(min(s.target_size) for s in specs) <= 10


# -- the generator's UAV conditions ---------------------------------------------------------

MAGENTA = (255, 0, 255)
BASE = ClipSpec(frames=40, width=200, height=150, target_size=(20, 14), seed=5)


def test_new_conditions_are_off_by_default() -> None:
    clip = generate_clip(BASE)
    assert clip.drawn_boxes is not None and np.array_equal(clip.drawn_boxes, clip.boxes)
    assert not np.isnan(clip.boxes).any()
    for tag in (ASPECT_RATIO_CHANGE, FULL_OCCLUSION, OUT_OF_VIEW, MOTION_BLUR):
        assert tag not in clip.attributes


def test_full_occlusion_hides_the_target_where_ground_truth_is_nan() -> None:
    clip = generate_clip(replace(BASE, full_occlusion=True, target_color=MAGENTA))
    hidden = np.isnan(clip.boxes).all(axis=1)
    assert FULL_OCCLUSION in clip.attributes and 2 <= hidden.sum() < 20 and not hidden[0]
    for t in np.flatnonzero(hidden):
        assert not np.all(clip.frames[t] == MAGENTA, axis=2).any()  # not one target pixel
    visible = np.flatnonzero(~hidden)
    np.testing.assert_array_equal(clip.boxes[visible], clip.drawn_boxes[visible])


def test_out_of_view_leaves_and_comes_back() -> None:
    clip = generate_clip(replace(BASE, out_of_view=True, target_color=MAGENTA))
    absent = np.isnan(clip.boxes).all(axis=1)
    assert OUT_OF_VIEW in clip.attributes and absent.any() and not absent[0] and not absent[-1]
    for t in np.flatnonzero(absent):
        assert not np.all(clip.frames[t] == MAGENTA, axis=2).any()
    seen = clip.boxes[~absent]
    # Ground truth is the visible part: inside the frame, also while partly outside.
    assert (seen[:, 0] >= 0).all() and (seen[:, 0] + seen[:, 2] <= BASE.width + 1e-9).all()
    assert (seen[:, 1] >= 0).all() and (seen[:, 1] + seen[:, 3] <= BASE.height + 1e-9).all()
    assert (seen[:, 2] > 0).all() and (seen[:, 3] > 0).all()


def test_aspect_change_keeps_the_area() -> None:
    clip = generate_clip(replace(BASE, aspect_change=0.5))
    w, h = clip.boxes[:, 2], clip.boxes[:, 3]
    assert (w[-1] / h[-1]) / (w[0] / h[0]) == pytest.approx(1.5)
    np.testing.assert_allclose(w * h, w[0] * h[0])
    assert ASPECT_RATIO_CHANGE in clip.attributes


def test_blur_and_low_resolution_change_only_the_pixels() -> None:
    plain = generate_clip(BASE)
    blurred = generate_clip(replace(BASE, motion_blur=4.0))
    assert MOTION_BLUR in blurred.attributes
    np.testing.assert_array_equal(plain.boxes, blurred.boxes)
    assert np.array_equal(plain.frames[0], blurred.frames[0])  # the init frame stays sharp
    sharpness = [cv2.Laplacian(c.frames[10], cv2.CV_64F).var() for c in (plain, blurred)]
    assert sharpness[1] < 0.5 * sharpness[0]
    low = generate_clip(replace(BASE, target_size=(30, 20), downscale=3))
    assert LOW_RESOLUTION in low.attributes and low.frames[0].shape == (150, 200, 3)


# -- mtt-eval end to end ----------------------------------------------------------------------


def _mtt_eval(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mtt_runtime.evaluation.cli", *args],
                          capture_output=True, text=True, timeout=300)


def test_mtt_eval_end_to_end(small_model_dir: Path, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    cache, out = tmp_path / "cache", tmp_path / "out"
    suite = ensure_suite("tiny", cache)
    # Another tracker's pysot result folder: the ground truth itself (NaN rows and all).
    oracle = tmp_path / "oracle"
    oracle.mkdir()
    for seq in load_dataset(suite).sequences:
        (oracle / f"{seq.name}.txt").write_text(seq.gt_path.read_text())
    # A result file left in --out by an earlier run over another sequence.
    (out / "results").mkdir(parents=True)
    (out / "results" / "earlier_seq.txt").write_text("1,2,3,4\n")
    done = _mtt_eval("--suite", "tiny", "--cache", str(cache), "--model", str(small_model_dir),
                     "--out", str(out), "--workers", "2", "--compare", f"Oracle={oracle}")
    assert done.returncode == 0, done.stderr
    # Kept, and said so in one line; the summary scores this run's sequences only.
    assert (out / "results" / "earlier_seq.txt").read_text() == "1,2,3,4\n"
    notes = [line for line in done.stderr.splitlines() if "note:" in line]
    assert len(notes) == 1 and "1 result file(s)" in notes[0] and "earlier_seq.txt" in notes[0]
    for name in ("tiny_a", "tiny_b"):
        lines = (out / "results" / f"{name}.txt").read_text().splitlines()
        assert len(lines) == 5 and all(line.count(",") == 3 for line in lines)
    summary = json.loads((out / "summary.json").read_text())
    keys = {"precision", "norm_precision", "success_auc"}
    assert keys <= set(summary["overall"])
    assert set(summary["sequences"]) == {"tiny_a", "tiny_b"}
    assert all(keys <= set(v) for v in summary["sequences"].values())
    assert summary["fps"] > 0 and summary["workers"] == 2
    assert 0.0 <= summary["memory_update_rate"] <= 1.0
    assert OUT_OF_VIEW in summary["attributes"]
    oracle_scores = summary["compared"]["Oracle"]["overall"]
    assert oracle_scores["precision"] == 1.0 and oracle_scores["success_auc"] == pytest.approx(
        20 / 21, abs=1e-6)
    table = (out / "table.md").read_text()
    assert "| MT-Track |" in table and "| Oracle |" in table
    assert "| MT-Track |" in done.stdout
    for png in ("success.png", "precision.png"):
        image = cv2.imread(str(out / png))
        assert image is not None and image.shape == (480, 640, 3)
        assert image.std() > 10  # not a blank canvas

    # Scoring result folders alone: the earlier run's output folder is read as one.
    again = _mtt_eval("--suite", "tiny", "--cache", str(cache), "--no-track", "--no-plots",
                      "--out", str(tmp_path / "scored"), "--compare", f"Ours={out}",
                      "--compare", str(oracle))
    assert again.returncode == 0, again.stderr
    scored = json.loads((tmp_path / "scored" / "summary.json").read_text())
    assert scored["tracker"] == "Ours"
    assert scored["overall"] == summary["overall"]
    assert scored["fps"] == summary["fps"]
    assert set(scored["compared"]) == {"oracle"}


def test_mtt_eval_user_errors_are_one_line(tmp_path: Path) -> None:
    for args, message in (
        ((), "either DATASET_DIR or --suite"),
        ((str(tmp_path / "none"),), "no such dataset folder"),
        (("--suite", "tiny", "--cache", str(tmp_path), "--no-track"), "--no-track needs"),
        (("--suite", "tiny", "--cache", str(tmp_path), "--compare", str(tmp_path / "x")),
         "no such result folder"),
    ):
        done = _mtt_eval(*args)
        assert done.returncode == 2, done.stderr
        lines = done.stderr.strip().splitlines()
        assert lines[-1].startswith("mtt-eval: error:") and message in lines[-1]


@pytest.mark.parametrize("tau", ["nan", "inf", "1_0"])
def test_mtt_eval_bad_tau_is_one_line_and_creates_nothing(tmp_path: Path, tau: str) -> None:
    from click.testing import CliRunner

    from mtt_runtime.evaluation.cli import eval_main

    model = tmp_path / "model"
    model.mkdir()
    (model / "manifest.json").write_text("{}")  # refused later, at load: --tau must fail first
    dataset = tmp_path / "seq"
    write_otb_sequence(generate_clip(ClipSpec(frames=3, width=64, height=48,
                                              target_size=(16, 12))), dataset)
    result = CliRunner().invoke(eval_main, [str(dataset), "--model", str(model), "--tau", tau,
                                            "--out", str(tmp_path / "out"), "--workers", "1"])
    assert result.exit_code == 2
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mtt-eval: error: ") and "--tau" in lines[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc/self/fd")
@pytest.mark.parametrize("failing", ["table.md", "success.png"])
def test_a_full_disk_leaves_the_previous_outputs_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failing: str
) -> None:
    pytest.importorskip("matplotlib")
    from click.testing import CliRunner
    from diskfull import no_space_error

    from mtt_runtime.evaluation.cli import eval_main

    dataset = tmp_path / "seq"
    write_otb_sequence(generate_clip(ClipSpec(frames=4, width=64, height=48,
                                              target_size=(16, 12))), dataset)
    results = tmp_path / "results"
    results.mkdir()
    (results / "seq.txt").write_text((dataset / "groundtruth_rect.txt").read_text())
    out = tmp_path / "out"

    def run(name: str):
        return CliRunner().invoke(eval_main, [str(dataset), "--no-track", "--out", str(out),
                                              "--compare", f"{name}={results}"])

    assert run("First").exit_code == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {"summary.json", "table.md", "success.png"} <= set(before)
    real = os.fsync

    def fsync(fd: int) -> None:
        if failing in os.readlink(f"/proc/self/fd/{fd}"):
            raise no_space_error()
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    result = run("Second")  # another name: every file would change
    assert result.exit_code == 2
    lines = result.stderr.splitlines()
    assert lines[-1] == f"mtt-eval: error: {out / failing}: cannot write (No space left on device)"
    assert "Traceback" not in result.output
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


# -- rivals (benchmarks/rivals.py) ------------------------------------------------------------


def test_rivals_table_through_the_same_harness(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from benchmarks import rivals

    suite = ensure_suite("tiny", tmp_path / "cache")
    oracle = tmp_path / "oracle"
    oracle.mkdir()
    for seq in load_dataset(suite).sequences:
        (oracle / f"{seq.name}.txt").write_text(seq.gt_path.read_text())
    out = tmp_path / "bench"
    code = rivals.main([str(suite), "--trackers", "MIL,KCF,CSRT", "--with", f"Oracle={oracle}",
                        "--workers", "1", "--out", str(out), "--work", str(tmp_path / "work"),
                        "--quiet"])
    assert code == 0
    table = (out / "rivals.md").read_text()
    assert "| MIL |" in table and "| Oracle |" in table
    for name in ("KCF", "CSRT"):  # a row where contrib is installed, a reason where not
        assert f"| {name} |" in table or (
            f"- {name}: not run:" in table and "opencv-contrib-python-headless" in table
        )
    document = json.loads((out / "rivals.json").read_text())
    assert document["trackers"]["MIL"]["fps"] > 0
    assert document["trackers"]["Oracle"]["precision"] == 1.0
    assert len((tmp_path / "work" / "MIL" / "results" / "tiny_a.txt").read_text().splitlines()) == 5
    for png in ("rivals_success.png", "rivals_precision.png"):
        assert cv2.imread(str(out / png)).shape == (480, 640, 3)


# -- tau ablation (benchmarks/tau_ablation.py) --------------------------------------------------


def test_tau_ablation_table_plot_and_update_counts(small_model_dir: Path, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from benchmarks import tau_ablation

    out = tmp_path / "bench"
    # -1e6: below any confidence, so the rule fires on every tracked frame.
    code = tau_ablation.main(["--suite", "tiny", "--cache", str(tmp_path / "cache"),
                              "--model", str(small_model_dir), "--taus", "off,-1e6,1e6",
                              "--workers", "1", "--out", str(out), "--work",
                              str(tmp_path / "work"), "--quiet"])
    assert code == 0
    rows = {r["label"]: r for r in json.loads((out / "tau_ablation.json").read_text())["rows"]}
    assert rows["off"]["update_rate"] == 0.0 and rows["off"]["tau"] is None
    assert rows["-1e6"]["update_rate"] == 1.0
    assert rows["1e6"]["update_rate"] == 0.0
    # Off and a tau nothing beats track alike: the same boxes, the same scores.
    for name in ("tiny_a", "tiny_b"):
        off = (tmp_path / "work" / "tau_off" / f"{name}.txt").read_text()
        assert off == (tmp_path / "work" / "tau_1e6" / f"{name}.txt").read_text()
    table = (out / "tau_ablation.md").read_text()
    assert "| off |" in table and "| tau = -1e6 |" in table
    image = cv2.imread(str(out / "tau_ablation.png"))
    assert image is not None and image.std() > 10


@pytest.mark.parametrize("taus, message", [
    ("off,x", "'x' is not a number"),
    ("inf", "(a tau or 'off') must be a finite number"),
    ("1,1.0", "given twice"),
    (",", "no setting"),
])
def test_tau_ablation_rejects_bad_settings_in_one_line(
    taus: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from benchmarks import tau_ablation

    assert tau_ablation.main(["--taus", taus, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tau_ablation.py: error:") and message in err[0]
    assert not (tmp_path / "tau_ablation.md").exists()


def test_a_failed_write_leaves_the_previous_result_set_whole(tmp_path: Path) -> None:
    from benchmarks.harness_cli import write_together
    from mtt_runtime.errors import MttError

    write_together(tmp_path, {"a.md": lambda p: p.write_text("old a"),
                              "b.json": lambda p: p.write_text("old b")})

    def fail(path: Path) -> None:
        path.write_text("half")
        raise OSError(28, "No space left on device")

    with pytest.raises(MttError, match="cannot write .No space left on device"):
        write_together(tmp_path, {"a.md": lambda p: p.write_text("new a"), "b.json": fail})
    assert (tmp_path / "a.md").read_text() == "old a"  # not a new table beside an old JSON
    assert (tmp_path / "b.json").read_text() == "old b"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.md", "b.json"]  # no temp left


def test_tau_ablation_unwritable_out_is_one_line_and_leaves_nothing(
    small_model_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from benchmarks import tau_ablation

    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code = tau_ablation.main(["--suite", "tiny", "--cache", str(tmp_path / "cache"),
                              "--model", str(small_model_dir), "--taus", "off",
                              "--workers", "1", "--out", str(blocker / "out"),
                              "--work", str(tmp_path / "work"), "--quiet"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("tau_ablation.py: error: --out") and "cannot write" in err[-1]
    assert "Traceback" not in "\n".join(err)
    assert blocker.read_text() == "not a folder"
