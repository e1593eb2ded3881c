"""What an instance fusion's retrieval did: statistics of its matches (``contrastalign-matches``).

Input, per sample, one entry of the fusion's ``viz["instances"]`` (``ContrastAlignFusion._viz``,
``ContrastAlignLocalFusion._viz``), in the LiDAR frame (metres):

- ``lidar_boxes`` (N, >= 2): the LiDAR proposals (the retrieval's anchors);
- ``candidate_xy`` (N, K, 2): the BEV centres of each anchor's K retrieval candidates (NaN
  padding), and ``match_slot`` (N,): the chosen one's slot, -1 for none; or, instead, camera
  proposals ``camera_boxes`` (M, >= 2), ``match`` (N,) into them (-1 for none) and optionally
  ``candidates`` (N, K) into them (-1 padding; every camera proposal when absent);
- ``similarity`` (N,): the match's similarity (or attention weight);
- optionally ``camera_boxes`` (M, >= 2) and ``match`` (N,): the camera proposals and the matched
  one's index, for the camera-recall, nearest-distance and ``match_is_nearest`` figures;

with the sample's GT boxes (G, >= 2) and their camera counterparts (G, >= 2; where the camera
branch places each object, ``data/misalign.py:camera_counterparts``; NaN where unknown; the box
centres on clean data), in the same frame.

A LiDAR proposal is *on* a GT object when its BEV centre lies within ``radius`` metres of that
object's centre, the nearest one; a candidate (or camera proposal) is on an object by the same
rule applied to the *counterparts*: it holds the object where the camera branch put it. That is
identity, not place: under spatial misalignment a candidate at the displaced counterpart is on
the object, one at the object's true place is not. (nuScenes' centre-distance thresholds span
0.5 to 4 m; 2 m is the middle one.) ``summarize`` turns the per-sample sums into:

- ``lidar_proposals`` / ``camera_proposals``: mean count per sample;
- ``lidar_recall``: the fraction of GT objects with a LiDAR proposal on them; ``camera_recall``:
  the same for camera proposals, by the objects' true centres (where the camera proposals land);
- ``matched``: the fraction of LiDAR proposals with a match; ``similarity``: its mean;
- ``match_distance_m``: the median BEV distance between a LiDAR proposal and its match;
- ``nearest_distance_m``: the median distance from a LiDAR proposal to the nearest camera
  proposal; ``match_is_nearest``: the fraction of camera-proposal matches that are it;
- of the LiDAR proposals on an object with a known counterpart (the retrieval's targets):
  ``candidate_recall``, the fraction whose candidate set holds a candidate on the same object
  (the ceiling of any retrieval over that set), and ``same_object``, the fraction matched to a
  candidate on the same object (no match counts as a miss); ``same_object_matched`` is the
  latter among the matched ones only;
- ``same_place``: of the matched LiDAR proposals on an object, the fraction whose match lies
  within ``radius`` of that object's *true* centre (the geometric rule; equal to
  ``same_object_matched`` on clean data).

Matches to candidates of any score count: nothing is dropped for a low proposal score.
"""

from __future__ import annotations

import numpy as np

_SUMS = (
    "samples",
    "lidar",
    "camera",
    "gt",
    "gt_lidar_hit",
    "gt_camera_hit",
    "matched",
    "similarity_sum",
    "camera_matched",
    "match_is_nearest",
    "matched_on_object",
    "same_place",
    "targets",
    "candidate_hit",
    "same_object",
    "targets_matched",
)


def _xy(boxes) -> np.ndarray:
    """(N, 2) BEV centres of boxes (N, >= 2), float64."""
    b = np.asarray(boxes, dtype=np.float64)
    if b.size == 0:
        return np.zeros((0, 2))
    return b.reshape(-1, b.shape[-1])[:, :2]


def _assign(xy: np.ndarray, gt_xy: np.ndarray, radius: float) -> np.ndarray:
    """(...,) index of the nearest finite GT point within ``radius`` of each of xy (..., 2);
    -1 if none (and for NaN points)."""
    shape = xy.shape[:-1]
    flat = xy.reshape(-1, 2)
    if len(flat) == 0 or len(gt_xy) == 0:
        return np.full(shape, -1, dtype=np.int64)
    g = np.where(np.isfinite(gt_xy), gt_xy, np.inf)
    with np.errstate(invalid="ignore"):
        d = np.linalg.norm(flat[:, None, :] - g[None, :, :], axis=-1)  # (N, G)
    d = np.where(np.isfinite(d), d, np.inf)
    idx = d.argmin(1)
    out = np.where(d[np.arange(len(flat)), idx] <= radius, idx, -1)
    return out.reshape(shape)


def _candidates(entry: dict, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(candidate_xy (N, K, 2), match_slot (N,)) from either form of entry."""
    if "candidate_xy" in entry:
        cand = np.asarray(entry["candidate_xy"], dtype=np.float64).reshape(n, -1, 2)
        slot = np.asarray(entry["match_slot"], dtype=np.int64).reshape(-1)
        if len(slot) != n:
            raise ValueError(f"match_slot ({len(slot)}) needs one entry per LiDAR proposal ({n})")
        if (slot >= cand.shape[1]).any():
            raise ValueError(
                f"match_slot indexes {int(slot.max())} but there are {cand.shape[1]} candidate slots"
            )
        return cand, slot
    cxy = _xy(entry.get("camera_boxes", np.zeros((0, 2))))
    match = np.asarray(entry["match"], dtype=np.int64).reshape(-1)
    if len(match) != n:
        raise ValueError(f"match ({len(match)}) needs one entry per LiDAR proposal ({n})")
    if (match >= len(cxy)).any():
        raise ValueError(f"match indexes {int(match.max())} but there are {len(cxy)} camera proposals")
    idx = entry.get("candidates")
    idx = (
        np.tile(np.arange(len(cxy)), (n, 1))
        if idx is None
        else np.asarray(idx, dtype=np.int64).reshape(n, -1)
    )
    cand = np.full((*idx.shape, 2), np.nan)
    ok = idx >= 0
    cand[ok] = cxy[idx[ok]]
    slot = np.full(n, -1, dtype=np.int64)
    for i in np.flatnonzero(match >= 0):
        hits = np.flatnonzero(idx[i] == match[i])
        if len(hits) == 0:  # a match outside the listed candidates: give it a slot of its own
            cand = np.concatenate([cand, np.full((n, 1, 2), np.nan)], 1)
            cand[i, -1] = cxy[match[i]]
            slot[i] = cand.shape[1] - 1
        else:
            slot[i] = hits[0]
    return cand, slot


def sample_match_counts(
    entry: dict, gt_boxes: np.ndarray, radius: float = 2.0, gt_counterparts: np.ndarray | None = None
) -> dict:
    """Sums for one sample (see the module docstring); ``distances`` holds (match, nearest) lists.

    entry: see the module docstring. gt_boxes (G, >= 2); gt_counterparts (G, >= 2) or None
    (the box centres). All in one BEV frame, metres.
    """
    lxy, gxy = _xy(entry["lidar_boxes"]), _xy(gt_boxes)
    kxy = gxy if gt_counterparts is None else _xy(gt_counterparts)
    if len(kxy) != len(gxy):
        raise ValueError(f"gt_counterparts ({len(kxy)}) needs one row per GT box ({len(gxy)})")
    n = len(lxy)
    sim = np.asarray(entry["similarity"], dtype=np.float64).reshape(-1)
    if len(sim) != n:
        raise ValueError(f"similarity ({len(sim)}) needs one entry per LiDAR proposal ({n})")
    cand, slot = _candidates(entry, n)
    cxy = _xy(entry.get("camera_boxes", np.zeros((0, 2))))
    ok = slot >= 0
    mxy = np.full((n, 2), np.nan)
    mxy[ok] = cand[np.flatnonzero(ok), slot[ok]]
    l_obj, c_obj = _assign(lxy, gxy, radius), _assign(cxy, gxy, radius)
    cand_obj = _assign(cand, kxy, radius)  # (N, K) by identity
    m_obj = _assign(mxy, kxy, radius)
    m_place = _assign(mxy, gxy, radius)
    out = dict.fromkeys(_SUMS, 0.0)
    out.update(samples=1.0, lidar=float(n), camera=float(len(cxy)), gt=float(len(gxy)))
    out["gt_lidar_hit"] = float(len(set(l_obj[l_obj >= 0].tolist())))
    out["gt_camera_hit"] = float(len(set(c_obj[c_obj >= 0].tolist())))
    out["matched"] = float(ok.sum())
    out["similarity_sum"] = float(sim[ok].sum())
    on = l_obj >= 0
    out["matched_on_object"] = float((ok & on).sum())
    out["same_place"] = float((ok & on & (m_place == l_obj)).sum())
    target = on & np.isfinite(kxy[np.maximum(l_obj, 0)]).all(-1) if len(gxy) else np.zeros(n, bool)
    out["targets"] = float(target.sum())
    out["candidate_hit"] = float((target & (cand_obj == l_obj[:, None]).any(1)).sum())
    out["same_object"] = float((target & ok & (m_obj == l_obj)).sum())
    out["targets_matched"] = float((target & ok).sum())
    match_d = np.linalg.norm(mxy[ok] - lxy[ok], axis=1).tolist()
    nearest_d: list[float] = []
    if len(cxy) and n:
        d = np.linalg.norm(lxy[:, None, :] - cxy[None, :, :], axis=-1)  # (N, M)
        nearest = d.argmin(1)
        nearest_d = d[np.arange(n), nearest].tolist()
        if "match" in entry:
            match = np.asarray(entry["match"], dtype=np.int64).reshape(-1)
            out["camera_matched"] = float((match >= 0).sum())
            out["match_is_nearest"] = float(((match == nearest) & (match >= 0)).sum())
    out["distances"] = (match_d, nearest_d)
    return out


def summarize(counts: list[dict]) -> dict:
    """The statistics of the module docstring from ``sample_match_counts`` results (NaN where a
    ratio has nothing to count)."""
    tot = {k: sum(c[k] for c in counts) for k in _SUMS}
    match_d = [x for c in counts for x in c["distances"][0]]
    nearest_d = [x for c in counts for x in c["distances"][1]]

    def ratio(a, b):
        return tot[a] / tot[b] if tot[b] else float("nan")

    return {
        "samples": int(tot["samples"]),
        "lidar_proposals": ratio("lidar", "samples"),
        "camera_proposals": ratio("camera", "samples"),
        "lidar_recall": ratio("gt_lidar_hit", "gt"),
        "camera_recall": ratio("gt_camera_hit", "gt"),
        "matched": ratio("matched", "lidar"),
        "similarity": ratio("similarity_sum", "matched"),
        "match_distance_m": float(np.median(match_d)) if match_d else float("nan"),
        "nearest_distance_m": float(np.median(nearest_d)) if nearest_d else float("nan"),
        "match_is_nearest": ratio("match_is_nearest", "camera_matched"),
        "targets": int(tot["targets"]),
        "candidate_recall": ratio("candidate_hit", "targets"),
        "same_object": ratio("same_object", "targets"),
        "same_object_matched": ratio("same_object", "targets_matched"),
        "same_place": ratio("same_place", "matched_on_object"),
    }


COLUMNS = (
    ("lidar_proposals", "L props", "{:.1f}"),
    ("camera_proposals", "C props", "{:.1f}"),
    ("lidar_recall", "L recall", "{:.2f}"),
    ("camera_recall", "C recall", "{:.2f}"),
    ("matched", "matched", "{:.2f}"),
    ("similarity", "sim", "{:.2f}"),
    ("match_distance_m", "d match", "{:.2f}"),
    ("nearest_distance_m", "d nearest", "{:.2f}"),
    ("match_is_nearest", "=nearest", "{:.2f}"),
    ("candidate_recall", "cand recall", "{:.2f}"),
    ("same_object", "same obj", "{:.2f}"),
    ("same_object_matched", "same obj / matched", "{:.2f}"),
)


def format_match_table(stats: dict[str, dict]) -> str:
    """A Markdown table: one row per setting name, the columns of ``COLUMNS``."""
    head = "| setting | " + " | ".join(c[1] for c in COLUMNS) + " |"
    rule = "|---|" + "---:|" * len(COLUMNS)
    rows = [
        f"| {name} | " + " | ".join(fmt.format(s[key]) for key, _, fmt in COLUMNS) + " |"
        for name, s in stats.items()
    ]
    return "\n".join([head, rule, *rows])
