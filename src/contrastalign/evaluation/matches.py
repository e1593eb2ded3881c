"""What ContrastAlign's retrieval (InstanceFusion, inference) did: statistics of its matches.

Input, per sample, one entry of the fusion's ``viz["instances"]`` (``ContrastAlignFusion._viz``):
the LiDAR and camera proposals scoring at least ``viz_score_threshold``, in the LiDAR frame
(metres), each LiDAR proposal's matched camera proposal (``match``, -1 for none) and its cosine
similarity; with the sample's GT boxes (G, >= 2), also in the LiDAR frame.

A proposal is *on* a GT object when its BEV centre lies within ``radius`` metres of that object's
centre, the nearest one (nuScenes' tightest centre-distance threshold is 0.5 m and its loosest
4 m; 2 m is its middle one). Per sample, ``sample_match_counts`` returns sums; ``summarize``
turns the sums of many samples into:

- ``lidar_proposals`` / ``camera_proposals``: mean count per sample;
- ``lidar_recall`` / ``camera_recall``: the fraction of GT objects with a proposal on them;
- ``matched``: the fraction of LiDAR proposals with a match;
- ``similarity``: the mean similarity of the matches;
- ``match_distance_m``: the median BEV distance between a LiDAR proposal and its match;
- ``nearest_distance_m``: the median distance from a LiDAR proposal to the nearest camera
  proposal (what a purely geometric match would take);
- ``match_is_nearest``: the fraction of matches that are that nearest camera proposal;
- ``same_object``: of the matched LiDAR proposals on an object, the fraction whose match lies on
  the same object.

Under spatial misalignment the camera proposals move away from the objects (``camera_recall``
falls). A retrieval that follows them matches farther than the nearest camera proposal
(``match_distance_m`` above ``nearest_distance_m``); one that does not keeps matching the nearest.
``same_object`` is geometric: a displaced camera proposal carrying the right object's features
counts as another object, so under spatial noise it falls with ``camera_recall`` regardless.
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
    "match_is_nearest",
    "matched_on_object",
    "same_object",
)


def _xy(boxes) -> np.ndarray:
    """(N, 2) BEV centres of boxes (N, >= 2), float64."""
    b = np.asarray(boxes, dtype=np.float64)
    return b.reshape(-1, b.shape[-1])[:, :2]


def _assign(xy: np.ndarray, gt_xy: np.ndarray, radius: float) -> np.ndarray:
    """(N,) index of the nearest GT centre within ``radius`` of each of xy (N, 2); -1 if none."""
    if len(xy) == 0 or len(gt_xy) == 0:
        return np.full(len(xy), -1, dtype=np.int64)
    d = np.linalg.norm(xy[:, None, :] - gt_xy[None, :, :], axis=-1)  # (N, G)
    idx = d.argmin(1)
    return np.where(d[np.arange(len(xy)), idx] <= radius, idx, -1)


def sample_match_counts(entry: dict, gt_boxes: np.ndarray, radius: float = 2.0) -> dict:
    """Sums for one sample (see the module docstring); ``distances`` holds (match, nearest) lists.

    entry: ``lidar_boxes`` (N, >= 2), ``camera_boxes`` (M, >= 2), ``match`` (N,) into the camera
    boxes or -1, ``similarity`` (N,). gt_boxes: (G, >= 2). All in one BEV frame, metres.
    """
    lxy, cxy, gxy = _xy(entry["lidar_boxes"]), _xy(entry["camera_boxes"]), _xy(gt_boxes)
    match = np.asarray(entry["match"], dtype=np.int64).reshape(-1)
    sim = np.asarray(entry["similarity"], dtype=np.float64).reshape(-1)
    if len(match) != len(lxy) or len(sim) != len(lxy):
        raise ValueError(
            f"match ({len(match)}) and similarity ({len(sim)}) need one entry per LiDAR proposal ({len(lxy)})"
        )
    if (match >= len(cxy)).any():
        raise ValueError(f"match indexes {int(match.max())} but there are {len(cxy)} camera proposals")
    l_obj, c_obj = _assign(lxy, gxy, radius), _assign(cxy, gxy, radius)
    ok = match >= 0
    out = dict.fromkeys(_SUMS, 0.0)
    out.update(samples=1.0, lidar=float(len(lxy)), camera=float(len(cxy)), gt=float(len(gxy)))
    out["gt_lidar_hit"] = float(len(set(l_obj[l_obj >= 0].tolist())))
    out["gt_camera_hit"] = float(len(set(c_obj[c_obj >= 0].tolist())))
    out["matched"] = float(ok.sum())
    out["similarity_sum"] = float(sim[ok].sum())
    match_d: list[float] = []
    nearest_d: list[float] = []
    if len(cxy):
        d = np.linalg.norm(lxy[:, None, :] - cxy[None, :, :], axis=-1)  # (N, M)
        nearest = d.argmin(1)
        nearest_d = d[np.arange(len(lxy)), nearest].tolist()
        match_d = d[np.nonzero(ok)[0], match[ok]].tolist()
        out["match_is_nearest"] = float((match[ok] == nearest[ok]).sum())
        on = ok & (l_obj >= 0)
        out["matched_on_object"] = float(on.sum())
        out["same_object"] = float((c_obj[match[on]] == l_obj[on]).sum())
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
        "match_is_nearest": ratio("match_is_nearest", "matched"),
        "same_object": ratio("same_object", "matched_on_object"),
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
    ("same_object", "same obj", "{:.2f}"),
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
