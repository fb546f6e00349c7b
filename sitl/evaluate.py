"""Evaluation: how well a digital twin (scanner/twin.schema.json) matches the ground truth.

Products are matched by ID. The metrics, in the layout of the paper's Tables 2 and 3:

* **Detected**: truth products present in the twin (IDs not in the truth are counted apart).
* **Accuracy (%)**: the paper's metric: the share of detected products whose position lies
  within `margin_m` (2 cm) of the truth, after the best rigid alignment (rotation and
  translation, no scale) of the twin's layout to the truth: the rigid transform that puts
  the most products within the margin (consensus over pair hypotheses), refined by a
  least-squares (Kabsch) fit on those, so that a few wrong products do not drag the others.
* **Position error**: median and p95 of those aligned errors (cm); and the absolute error of
  the twin's lat/lon against the truth when the twin is georeferenced, with its own share
  within the margin.
* **Relations**: the share of north-up relations whose direction equals Algorithm 3 applied
  (with `scanner.direction.classify`) to the true offset under the same τ in metres: the
  relation's own `tau_m` (τ_px times the scale of the frames that saw it) when the twin
  records it and no `tau_m` is forced, else the twin-wide one (`default_tau_m`).
  Image-frame relations carry no heading, so they are counted but not judged.
* **Trustability**: the mean product trust (0–5).
* **Flags**: a product is *wrong* if its ID is not in the truth, its aligned error exceeds the
  margin, or (with no position) most of its judged relations are wrong; flagged (`verify`)
  products are split into really wrong and fine.

Everything here is pure: dicts in, an `Evaluation` out. Files are read and written by
`run_eval_files`.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sitl.errors import ScenarioError
from sitl.scenario import Scenario
from yardcore.camera import CameraModel, readable_altitude_m

DEFAULT_MARGIN_M = 0.02


@dataclass(frozen=True)
class ProductResult:
    id: str
    in_truth: bool
    error_m: float | None        # after alignment
    abs_error_m: float | None    # georeferenced
    relations_judged: int
    relations_correct: int
    flagged: bool
    wrong: bool
    trust: float


@dataclass(frozen=True)
class Evaluation:
    label: str
    products: int
    detected: int
    unknown_ids: tuple[str, ...]
    positioned: int
    accuracy_pct: float | None
    median_error_cm: float | None
    p95_error_cm: float | None
    georeferenced: int
    abs_median_error_cm: float | None
    abs_p95_error_cm: float | None
    abs_within_margin_pct: float | None
    relations: int
    relations_judged: int
    relations_correct: int
    relation_accuracy_pct: float | None
    mean_trust: float | None
    flagged: int
    flagged_wrong: int
    flagged_fine: int
    unflagged_wrong: int
    margin_m: float
    tau_m: float
    alignment: dict[str, float] | None
    per_product: tuple[ProductResult, ...] = field(repr=False, default=())


def rigid_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) minimising Σ|R·src + t − dst|² over rotations R (det +1) in 2-D (Kabsch)."""
    cs, cd = src.mean(0), dst.mean(0)
    h = (src - cs).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, d]) @ u.T
    return r, cd - r @ cs


def robust_rigid_fit(src: np.ndarray, dst: np.ndarray, margin_m: float,
                     hypotheses: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """The rigid fit that puts the most points within `margin_m`, refined by least squares.

    Hypotheses are the least-squares fit of all points and fits of random point pairs
    (seeded, so the result is deterministic); the one with the most inliers (then the
    smallest inlier residual) wins and is refitted on its inliers until they settle.
    """
    if len(src) == 1:
        return np.eye(2), dst[0] - src[0]
    rng = np.random.default_rng(0)
    cands = [rigid_fit(src, dst)]
    pairs = rng.integers(0, len(src), (hypotheses, 2))
    for i, j in pairs:
        if i != j and np.linalg.norm(src[i] - src[j]) > 1e-6:
            cands.append(rigid_fit(src[[i, j]], dst[[i, j]]))

    def score(rt: tuple[np.ndarray, np.ndarray]) -> tuple[int, float]:
        res = np.linalg.norm(src @ rt[0].T + rt[1] - dst, axis=1)
        inl = res <= margin_m
        return int(inl.sum()), -float(res[inl].sum())

    best = max(cands, key=score)
    keep = None
    for _ in range(5):
        res = np.linalg.norm(src @ best[0].T + best[1] - dst, axis=1)
        new_keep = res <= margin_m
        if new_keep.sum() < 2:
            break
        if keep is not None and np.array_equal(new_keep, keep):
            break
        keep = new_keep
        best = rigid_fit(src[keep], dst[keep])
    return best


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def default_tau_m(twin: dict[str, Any], scenario: Scenario) -> float:
    """The twin's τ in metres; or its τ in pixels at the planner's readable altitude."""
    params = twin.get("parameters") or {}
    tau_m = _num(params.get("tau_m"))
    if tau_m is not None and tau_m > 0:
        return tau_m
    tau_px = _num(params.get("tau_px")) or 15.0
    cam_d = params.get("camera") or {}
    cam = CameraModel(hfov_deg=_num(cam_d.get("hfov_deg")) or CameraModel().hfov_deg,
                      image_w_px=int(cam_d.get("image_w_px") or 3840), image_h_px=int(cam_d.get("image_h_px") or 2160))
    top = max((p.height_m for p in scenario.products), default=0.0)
    alt = readable_altitude_m(cam, scenario.tag.size_m, scenario.tag.modules, top)
    return tau_px * cam.gsd_m_px(alt - top)


def truth_direction(dx_m: float, dy_m: float, tau_m: float) -> str:
    """Algorithm 3 on a true offset (east, north) in metres, as the scanner applies it."""
    from scanner.direction import classify

    return classify(dx_m, -dy_m, tau_m).value


def _check_twin(twin: Any) -> None:
    if not isinstance(twin, dict):
        raise ScenarioError("twin: not a JSON object")
    if not str(twin.get("schema", "")).startswith("yardscan.twin/"):
        raise ScenarioError(f"twin: schema is {twin.get('schema')!r}, expected yardscan.twin/1")
    for key in ("products", "relations"):
        if not isinstance(twin.get(key), list):
            raise ScenarioError(f"twin: '{key}' must be a list")
    for i, p in enumerate(twin["products"]):
        if not isinstance(p, dict) or not isinstance(p.get("id"), str):
            raise ScenarioError(f"twin: products[{i}] needs a string 'id'")
    for i, r in enumerate(twin["relations"]):
        if not isinstance(r, dict) or not all(isinstance(r.get(k), str) for k in ("from", "to", "direction")):
            raise ScenarioError(f"twin: relations[{i}] needs string 'from', 'to' and 'direction'")


def evaluate(twin: dict[str, Any], scenario: Scenario, tau_m: float | None = None,
             margin_m: float = DEFAULT_MARGIN_M, label: str | None = None) -> Evaluation:
    """Compare `twin` (a parsed twin.json) with `scenario`'s ground truth."""
    from sitl.scenario_io import frame_of

    _check_twin(twin)
    if margin_m <= 0:
        raise ScenarioError(f"the accuracy margin must be positive, got {margin_m}")
    tau = default_tau_m(twin, scenario) if tau_m is None else tau_m
    if tau <= 0:
        raise ScenarioError(f"tau must be positive, got {tau}")
    truth = scenario.by_id()
    twin_products = {p["id"]: p for p in twin["products"]}
    detected = [i for i in twin_products if i in truth]
    unknown = tuple(sorted(i for i in twin_products if i not in truth))

    # Relative layout, aligned rigidly onto the truth.
    pos_ids, src, dst = [], [], []
    for i in detected:
        pos = twin_products[i].get("position") or {}
        x, y = _num(pos.get("x_m")), _num(pos.get("y_m"))
        if x is not None and y is not None:
            pos_ids.append(i)
            src.append((x, y))
            dst.append((truth[i].x_m, truth[i].y_m))
    errors: dict[str, float] = {}
    alignment = None
    if pos_ids:
        s, d = np.array(src), np.array(dst)
        r, t = robust_rigid_fit(s, d, margin_m)
        res = np.linalg.norm(s @ r.T + t - d, axis=1)
        errors = dict(zip(pos_ids, res.tolist()))
        alignment = {"rotation_deg": math.degrees(math.atan2(r[1, 0], r[0, 0])), "tx_m": float(t[0]),
                     "ty_m": float(t[1])}

    # Absolute (georeferenced) positions.
    frame = frame_of(scenario)
    abs_errors: dict[str, float] = {}
    for i in detected:
        pos = twin_products[i].get("position") or {}
        lat, lon = _num(pos.get("lat")), _num(pos.get("lon"))
        if lat is not None and lon is not None:
            x, y = frame.to_local(lon, lat)
            abs_errors[i] = math.hypot(float(x) - truth[i].x_m, float(y) - truth[i].y_m)

    # Relations.
    judged: dict[str, int] = {}
    correct: dict[str, int] = {}
    n_judged = n_correct = 0
    for rel in twin["relations"]:
        a, b = rel["from"], rel["to"]
        if rel.get("frame", twin.get("frame")) != "north-up" or a not in truth or b not in truth:
            continue
        # Algorithm 3's τ is in pixels: judge under the metric τ the scanner applied to this
        # relation (τ_px × its frames' scale) when the twin records it, else the global one.
        rel_tau = _num(rel.get("tau_m")) if tau_m is None else None
        want = truth_direction(truth[b].x_m - truth[a].x_m, truth[b].y_m - truth[a].y_m,
                               rel_tau if rel_tau is not None and rel_tau > 0 else tau)
        ok = rel["direction"] == want
        n_judged += 1
        n_correct += ok
        for pid in (a, b):
            judged[pid] = judged.get(pid, 0) + 1
            correct[pid] = correct.get(pid, 0) + ok

    per = []
    for i, p in twin_products.items():
        err = errors.get(i)
        if i not in truth:
            wrong = True
        elif err is not None:
            wrong = err > margin_m
        else:
            wrong = judged.get(i, 0) > 0 and correct.get(i, 0) * 2 < judged[i]
        per.append(ProductResult(i, i in truth, err, abs_errors.get(i), judged.get(i, 0), correct.get(i, 0),
                                 p.get("flag") == "verify", wrong, _num(p.get("trust")) or 0.0))

    errs = np.array(list(errors.values()))
    abs_errs = np.array(list(abs_errors.values()))
    trusts = [q.trust for q in per]
    flagged = [q for q in per if q.flagged]

    def pct(n: int, d: int) -> float | None:
        return 100.0 * n / d if d else None

    def cm(a: np.ndarray, q: float) -> float | None:
        return float(np.percentile(a, q) * 100) if len(a) else None

    return Evaluation(
        label=label or scenario.preset or f"{len(truth)} products",
        products=len(truth), detected=len(detected), unknown_ids=unknown, positioned=len(errors),
        accuracy_pct=pct(int((errs <= margin_m).sum()), len(detected)) if len(errs) else None,
        median_error_cm=cm(errs, 50), p95_error_cm=cm(errs, 95),
        georeferenced=len(abs_errors), abs_median_error_cm=cm(abs_errs, 50), abs_p95_error_cm=cm(abs_errs, 95),
        abs_within_margin_pct=pct(int((abs_errs <= margin_m).sum()), len(abs_errs)),
        relations=len(twin["relations"]), relations_judged=n_judged, relations_correct=n_correct,
        relation_accuracy_pct=pct(n_correct, n_judged),
        mean_trust=float(np.mean(trusts)) if trusts else None,
        flagged=len(flagged), flagged_wrong=sum(q.wrong for q in flagged),
        flagged_fine=sum(not q.wrong for q in flagged), unflagged_wrong=sum(q.wrong and not q.flagged for q in per),
        margin_m=margin_m, tau_m=tau, alignment=alignment, per_product=tuple(per),
    )


TABLE_HEADER = ("| Products | Detected | Accuracy (%) | Trustability (max 5) | Median err (cm) | p95 err (cm) "
                "| Abs. median (cm) | Abs. within {margin} (%) | Relations correct (%) | Flagged wrong / fine |")


def _f(v: float | None, digits: int = 1) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def table_row(e: Evaluation) -> str:
    return (f"| {e.products} | {e.detected} | {_f(e.accuracy_pct, 0)} | {_f(e.mean_trust)} | "
            f"{_f(e.median_error_cm, 2)} | {_f(e.p95_error_cm, 2)} | {_f(e.abs_median_error_cm, 2)} | "
            f"{_f(e.abs_within_margin_pct, 0)} | {_f(e.relation_accuracy_pct, 0)} | "
            f"{e.flagged_wrong} / {e.flagged_fine} |")


def to_markdown(evals: list[Evaluation]) -> str:
    margin = f"{evals[0].margin_m * 100:g} cm" if evals else "2 cm"
    header = TABLE_HEADER.format(margin=margin)
    sep = "|" + "|".join("---:" for _ in range(header.count("|") - 1)) + "|"
    lines = [header, sep] + [table_row(e) for e in evals]
    notes = []
    for e in evals:
        notes.append(f"- {e.label}: {e.positioned} positioned, {e.georeferenced} georeferenced, "
                     f"{len(e.unknown_ids)} unknown IDs, {e.relations_judged}/{e.relations} relations judged "
                     f"(τ = {e.tau_m * 100:.1f} cm), {e.flagged} flagged, {e.unflagged_wrong} wrong but not flagged.")
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n"


def to_json(e: Evaluation) -> dict[str, Any]:
    d = asdict(e)
    d["unknown_ids"] = list(e.unknown_ids)
    d["per_product"] = [asdict(p) for p in e.per_product]
    return {"schema": "yardscan.eval/1", **d}


def run_eval_files(twin_path: str | os.PathLike[str], scenario_path: str | os.PathLike[str],
                   output_stem: str | os.PathLike[str] | None = None, tau_m: float | None = None,
                   margin_m: float = DEFAULT_MARGIN_M, label: str | None = None) -> str:
    """Evaluate files; write <stem>.json and <stem>.md atomically; return the Markdown."""
    from sitl.scenario_io import read_scenario
    from yardcore.atomic_io import read_json, write_json_atomic, write_text_atomic

    tp = Path(twin_path)
    twin = read_json(tp, ScenarioError)
    scenario = read_scenario(scenario_path)
    try:
        e = evaluate(twin, scenario, tau_m, margin_m, label)
    except ScenarioError as exc:
        raise ScenarioError(f"{tp}: {exc}") from None
    stem = Path(output_stem) if output_stem else tp.with_name(tp.stem + ".eval")
    md = to_markdown([e])
    write_json_atomic(stem.with_name(stem.name + ".json"), to_json(e))
    write_text_atomic(stem.with_name(stem.name + ".md"), md)
    return md
