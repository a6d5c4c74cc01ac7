"""Label quality: synthetic flights against their truth, and the real Halmstad clips against
their hand-drawn boxes (with a size map calibrated on them, and on half of them).

    .venv/bin/python bench/label_quality.py [--synthetic-only | --real-only] [--flights 6]
        [--first-seed 100]

Targets (issue 2): synthetic, of frames where the drone is fully in view, >= 97 % labelled with
IoU >= 0.5, >= 99 % of written labels IoU >= 0.5, mean IoU >= 0.85; real, per clip and on average,
precision@0.5 of written labels >= 0.95 with recall >= 0.6. The real clips are scored with five
size maps: one fitted on all 12 clips, on each half (scored on the other), per clip on its first
10 labelled frames (scored on the rest), and per clip on all its hand boxes. A grid search over
linear maps then shows the best any one map reaches on every clip and on each half.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
from results import record

from vswarm_train.boxes import BoxXYXY
from vswarm_train.formats import read_json
from vswarm_train.label.autolabel import calibrate, run_labeller
from vswarm_train.label.compare import load_labels
from vswarm_train.label.config import LabelConfig
from vswarm_train.label.size_map import SizeMap
from vswarm_train.label.sources import open_source
from vswarm_train.synth import FlightConfig, write_flight

REAL = Path(__file__).resolve().parents[2] / "shared" / "real" / "halmstad-dev"
HAND_FRAMES = 10  # hand-corrected frames per clip in the per-clip calibration


def score(result, truth: dict, size: tuple[int, int], size_map: SizeMap | None = None, off=None):
    """(frames with truth, matched, labels, good labels, IoUs) for one flight.

    ``truth`` maps frame stem to normalised boxes (empty: no drone to find). ``off``, a list,
    collects the labels whose centre lies outside every true box: on something else, rather than
    on the drone with another idea of its size.
    """
    w, h = size
    labels = {i: d for i, _, d in result.decisions if d.labelled}
    frames = matched = good = 0
    ious = []
    for stem, boxes in truth.items():
        index = int(stem.split("_")[1])
        ref = [BoxXYXY(b.x1 * w, b.y1 * h, b.x2 * w, b.y2 * h) for b in boxes]
        d = labels.get(index)
        box = None if d is None else (size_map.apply(d.raw_box).clip(w, h) if size_map else d.box)
        if ref:
            frames += 1
        if box is None:
            continue
        iou = max((box.iou(r) for r in ref), default=0.0)
        ious.append(iou)
        cx, cy = box.center
        if off is not None and not any(r.x1 <= cx <= r.x2 and r.y1 <= cy <= r.y2 for r in ref):
            off.append(index)
        good += iou >= 0.5
        matched += bool(ref) and iou >= 0.5
    return frames, matched, len(ious), good, ious


def synthetic(n_flights: int, frames: int, cfg: LabelConfig, first_seed: int = 100) -> bool:
    tot = np.zeros(4)
    crossing = np.zeros(2)  # in-view frames with the drone over the swaying tree, matched
    all_ious: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(n_flights):
            folder = Path(tmp) / f"flight_{k}"
            config = FlightConfig(frames=frames, distractors=True)
            write_flight(folder, config, seed=first_seed + k)
            result = run_labeller(open_source(next(folder.glob("flight.*"))), cfg)
            truth_doc = read_json(folder / "truth.json")
            size = (truth_doc["width"], truth_doc["height"])
            warm = cfg.resolved_warmup(truth_doc["fps"])
            in_view = load_labels(folder / "truth.json", in_view_only=True)
            # frames where the drone is cut by the border count against precision, not recall
            everything = load_labels(folder / "truth.json")
            judged = {s: b for s, b in in_view.items() if int(s.split("_")[1]) >= warm}
            over_tree = {s: b for s, b in judged.items() if b and crosses_tree(truth_doc, s, b)}
            f, m, _, _, _ = score(result, judged, size)
            ft, mt, _, _, _ = score(result, over_tree, size)
            _, _, n, g, ious = score(result, everything, size)
            tot += [f, m, n, g]
            crossing += [ft, mt]
            all_ious += ious
            print(
                f"  flight {k}: in view {f}, labelled IoU>=0.5 {m} ({m / max(f, 1):.3f}; "
                f"{mt} of {ft} over the swaying tree); labels {n}, good {g} "
                f"({g / max(n, 1):.3f}), mean IoU {np.mean(ious):.3f}"
            )
    f, m, n, g = tot
    recall, precision, miou = m / f, g / n, float(np.mean(all_ious))
    setting = f"synthetic, {n_flights} flights x {frames} frames"
    # no same-run baseline: the labeller is judged against the truth and its targets
    record(
        "label_quality",
        f"{setting}: in-view frames labelled at IoU 0.5",
        recall,
        "share",
        target=">= 0.97",
    )
    record("label_quality", f"{setting}: labels at IoU 0.5", precision, "share", target=">= 0.99")
    record("label_quality", f"{setting}: mean IoU", miou, "IoU", target=">= 0.85")
    ft, mt = crossing
    print(
        f"synthetic ({n_flights} flights x {frames} frames, distractors, past the {warm}-frame "
        f"warm-up): in-view labelled@0.5 {recall:.3f} (>= 0.97), labels@0.5 {precision:.3f} "
        f"(>= 0.99), mean IoU {miou:.3f} (>= 0.85)\n"
        f"  of those in-view frames, the drone over the swaying tree: {mt:.0f} of {ft:.0f} "
        f"labelled ({mt / max(ft, 1):.3f}); elsewhere {m - mt:.0f} of {f - ft:.0f} "
        f"({(m - mt) / max(f - ft, 1):.3f})"
    )
    return recall >= 0.97 and precision >= 0.99 and miou >= 0.85


def crosses_tree(truth_doc: dict, stem: str, boxes: list[BoxXYXY]) -> bool:
    """Whether the drone's true box overlaps the swaying tree's (both normalised here)."""
    tree = truth_doc["frames"][int(stem.split("_")[1])].get("swaying_tree_xyxy")
    if tree is None:
        return False
    w, h = truth_doc["width"], truth_doc["height"]
    t = BoxXYXY(tree[0] / w, tree[1] / h, tree[2] / w, tree[3] / h)
    return any(b.x1 < t.x2 and t.x1 < b.x2 and b.y1 < t.y2 and t.y1 < b.y2 for b in boxes)


def real(cfg: LabelConfig) -> bool:
    clips = sorted(REAL.glob("videos/*.mp4"))
    runs = {}
    for clip in clips:
        source = open_source(clip)
        truth = load_labels(REAL / "yolo" / clip.stem)
        result = run_labeller(source, cfg)
        runs[clip.stem] = (result, truth, result.image_size)
    names = sorted(runs)

    def fit(subset):
        return calibrate([runs[n][0] for n in subset], [runs[n][1] for n in subset]).size_map

    def table(title, size_maps, scored, truths=None):
        """``size_maps``: one map for every clip, or a dict of one per clip; ``truths`` replaces
        a clip's reference frames (to leave out those a map was fitted on)."""
        print(title)
        ps, rs = [], []
        pooled = np.zeros(4)  # frames with a drone, matched, labels, good labels
        for n in scored:
            result, truth, size = runs[n]
            size_map = size_maps[n] if isinstance(size_maps, dict) else size_maps
            off: list[int] = []
            f, m, labels, good, _ = score(result, (truths or {}).get(n, truth), size, size_map, off)
            pooled += (f, m, labels, good)
            p = good / labels if labels else float("nan")
            r = m / f
            ps.append(p)
            rs.append(r)
            print(
                f"  {n}: labels {labels:4d}  precision {p:.3f}  recall {r:.3f}  "
                f"centre off the hand box {len(off)}"
            )
        print(
            f"  mean precision {np.nanmean(ps):.3f}  mean recall {np.mean(rs):.3f}  "
            f"(clips with no label: {sum(np.isnan(ps))}); all labels pooled: precision "
            f"{pooled[3] / max(pooled[2], 1):.3f}  recall {pooled[1] / pooled[0]:.3f}"
        )
        return ps, rs

    all_map = fit(names)
    print(f"size map (all clips): {all_map}")
    raw_ps, raw_rs = table("real clips, raw boxes (no size map):", None, names)
    ps, rs = table("real clips, size map calibrated on all 12:", all_map, names)
    for what, mapped, raw in (("precision", ps, raw_ps), ("recall", rs, raw_rs)):
        record(
            "label_quality",
            f"real, {len(names)} Halmstad clips: mean {what} at IoU 0.5, size map fitted on all",
            float(np.nanmean(mapped)),
            "share",
            "raw boxes (no size map)",
            float(np.nanmean(raw)),
            ">= 0.95" if what == "precision" else ">= 0.6",
        )
    half_a, half_b = names[0::2], names[1::2]
    table(
        f"real clips, size map calibrated on {half_a}, scored on the others:", fit(half_a), half_b
    )
    table(
        f"real clips, size map calibrated on {half_b}, scored on the others:", fit(half_b), half_a
    )
    # The user's workflow: hand-correct a few frames of each flight and fit its own map. The
    # hand boxes here keep a near-constant size per clip whatever the drone's, which no single
    # linear map for all clips follows.
    own, rest = {}, {}
    for n in names:
        result, truth, _ = runs[n]
        firsts = [f"frame_{i:06d}" for i, _, d in result.decisions if d.labelled][:HAND_FRAMES]
        firsts = [s for s in firsts if truth.get(s)]
        if len(firsts) < 2:
            own[n] = all_map
        else:
            own[n] = calibrate([result], [{s: truth[s] for s in firsts}]).size_map
        rest[n] = {s: b for s, b in truth.items() if s not in firsts}
    own_ps, own_rs = table(
        f"real clips, each with a size map fitted on its first {HAND_FRAMES} labelled frames, "
        "scored on the rest:",
        own,
        names,
        rest,
    )
    # How far any linear map could go: each clip's map fitted on all its hand boxes and scored
    # on the same frames. A clip below the target here is held back by its hand boxes (or by
    # the labeller's boxes), not by how few frames the map was fitted on.
    best = {}
    for n in names:
        result, truth, _ = runs[n]
        try:
            best[n] = calibrate([result], [truth]).size_map
        except ValueError:  # fewer than two labelled frames on the drone: the shared map
            best[n] = all_map
    best_ps, best_rs = table(
        "real clips, each with a size map fitted on all its hand boxes and scored on them "
        "(an upper bound for a linear map):",
        best,
        names,
    )
    linear_map_bounds({n: runs[n] for n in names}, half_a, half_b)
    best_ok = all(p >= 0.95 and r >= 0.6 for p, r in zip(best_ps, best_rs, strict=True))
    shared = all(p >= 0.95 and r >= 0.6 for p, r in zip(ps, rs, strict=True))
    per_clip = all(p >= 0.95 and r >= 0.6 for p, r in zip(own_ps, own_rs, strict=True))
    mean_ok = np.nanmean(ps) >= 0.95 and np.mean(rs) >= 0.6
    for what, (cp, cr) in (
        ("the shared map", (ps, rs)),
        (f"its own map (first {HAND_FRAMES} frames)", (own_ps, own_rs)),
        ("a map fitted on all its hand boxes (the linear bound)", (best_ps, best_rs)),
    ):
        met = sum(p >= 0.95 and r >= 0.6 for p, r in zip(cp, cr, strict=True))
        record(
            "label_quality",
            f"real, {len(names)} Halmstad clips: clips at precision >= 0.95 and recall >= 0.6 "
            f"with {what}",
            met,
            "clips",
            target=f"{len(names)} (box size differs by clip: issue 29)",
        )
    print(
        f"real targets (precision >= 0.95, recall >= 0.6): on average with the shared map "
        f"{'met' if mean_ok else 'NOT met'}; every clip with the shared map "
        f"{'met' if shared else 'NOT met'}; every clip with its own map "
        f"{'met' if per_clip else 'NOT met'}; every clip with a map fitted on all its hand "
        f"boxes {'met' if best_ok else 'NOT met'}"
    )
    return shared


def linear_map_bounds(runs: dict, half_a: list[str], half_b: list[str]) -> None:
    """Print the best that any one linear size map reaches on these raw boxes, over a grid of
    maps (w_scale 0.5..1.4 by 0.05, w_offset 14..33 px by 1, h_scale 0.3..1.4 by 0.05, h_offset
    14..33 px by 1): the highest precision of the worst clip with every clip's recall >= 0.6,
    and each half's highest mean precision. A figure below 0.95 here means that no map on the
    grid reaches the target, however it is fitted (on half A, a finer grid around the best map,
    w_scale by 0.025 and offsets by 0.5 px, found 0.9465): the clips' hand boxes disagree with
    each other, not with the fit.

    IoU's overlap factors into a width part and a height part, so each clip is scored for all
    width maps against all height maps at once.
    """
    wmaps = [(a, b) for a in np.arange(0.5, 1.41, 0.05) for b in np.arange(14.0, 34.0)]
    hmaps = [(c, d) for c in np.arange(0.3, 1.41, 0.05) for d in np.arange(14.0, 34.0)]
    precision, recall = [], []  # per clip, each (width maps, height maps)
    for result, truth, (w, h) in runs.values():
        raw, ref = [], []
        for index, _, d in result.decisions:
            if d.labelled:
                boxes = truth.get(f"frame_{index:06d}") or []
                b = boxes[0] if boxes else None  # one drone per frame in these clips
                raw.append(d.raw_box.as_list())
                ref.append([b.x1 * w, b.y1 * h, b.x2 * w, b.y2 * h] if b else [np.nan] * 4)
        raw, ref = np.array(raw).reshape(-1, 4), np.array(ref).reshape(-1, 4)
        pw, ow = _mapped_side(wmaps, raw[:, [0, 2]], ref[:, [0, 2]], w)
        ph, oh = _mapped_side(hmaps, raw[:, [1, 3]], ref[:, [1, 3]], h)
        inter = ow[:, None] * oh[None]
        ref_area = np.nan_to_num((ref[:, 2] - ref[:, 0]) * (ref[:, 3] - ref[:, 1]))
        good = inter >= 0.5 * (pw[:, None] * ph[None] + ref_area - inter)  # IoU >= 0.5
        frames = sum(bool(b) for b in truth.values())
        precision.append(good.mean(axis=2) if len(raw) else np.full(good.shape[:2], np.nan))
        recall.append(good.sum(axis=2) / frames)
    names = list(runs)
    precision, recall = np.array(precision), np.array(recall)
    worst = np.where((recall >= 0.6).all(axis=0), precision.min(axis=0), 0.0)
    i, j = np.unravel_index(np.argmax(worst), worst.shape)
    print(
        "best any one linear map reaches (grid search over maps, scored on all hand boxes):\n"
        f"  every clip: worst clip's precision {worst[i, j]:.3f} (w = {wmaps[i][0]:.2f} raw + "
        f"{wmaps[i][1]:.0f}, h = {hmaps[j][0]:.2f} raw + {hmaps[j][1]:.0f})"
    )
    for half in (half_a, half_b):
        rows = [names.index(n) for n in half]
        mean = np.where(recall[rows].mean(axis=0) >= 0.6, precision[rows].mean(axis=0), 0.0)
        print(f"  {half}: highest mean precision {mean.max():.3f}")


def _mapped_side(maps: list, raw: np.ndarray, ref: np.ndarray, limit: float):
    """Along one axis, for each (scale, offset) map and each box: the mapped raw interval's
    length, clipped to [0, limit], and its overlap with the reference interval (0 where none).
    ``raw`` and ``ref`` are (boxes, 2) pixel intervals; both results are (maps, boxes)."""
    scale, offset = np.array(maps).T[:, :, None]
    centre, length = raw.mean(axis=1), raw[:, 1] - raw[:, 0]
    half = np.maximum(1.0, scale * length + offset) / 2
    x1, x2 = np.maximum(0, centre - half), np.minimum(limit, centre + half)
    overlap = np.clip(np.minimum(x2, ref[:, 1]) - np.maximum(x1, ref[:, 0]), 0, None)
    return x2 - x1, np.nan_to_num(overlap)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--synthetic-only", action="store_true")
    parser.add_argument("--real-only", action="store_true")
    parser.add_argument("--flights", type=int, default=6)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument(
        "--first-seed",
        type=int,
        default=100,
        help="seed of the first synthetic flight (the others follow); the targets are judged "
        "on 100..105, other seeds show whether a change holds on flights it was not tuned on",
    )
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="LabelConfig overrides, e.g. dist2_threshold=300",
    )
    args = parser.parse_args()
    overrides = {}
    for item in args.set:
        key, value = item.split("=", 1)
        overrides[key] = type(getattr(LabelConfig(), key) or 0.0)(value)
    cfg = LabelConfig(**overrides)
    print(f"labeller settings: {overrides or 'defaults'}")
    ok = True
    if not args.real_only:
        ok &= synthetic(args.flights, args.frames, cfg, args.first_seed)
    if not args.synthetic_only:
        ok &= real(cfg)
    print("targets met" if ok else "targets NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
