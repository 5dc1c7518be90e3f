"""DR-SPAAM's own tracklets: detections associated across scans through the attention (the paper's Sec. V-F,
"Temporal Association"; issue 25).

DR-SPAAM's spatial attention weighs, for every cutout ``n`` of the new scan, the templates of the cutouts
``n - w//2 .. n + w//2`` of the scan before (its band, ``(N, w)``). The paper reads it as an association of points
across scans: a point of the new scan corresponds to the template point it attends to most. A detection is
the group of points that voted for it (post-processing's ``instance_mask``), so :func:`associate` links each
new detection to the previous scan's detection that the most of its points attend to most, if the two lie
within ``max_dist`` (0.5 m, the paper's) of each other. Chains of links are tracklets.

Each previous detection takes at most one new one (the nearest of those that chose it), so that a tracklet never
splits. Ties in the vote go to the nearer previous detection.
"""
from __future__ import annotations

import numpy as np

__all__ = ["associate", "MAX_DIST"]

#: the paper's association radius (m)
MAX_DIST = 0.5


def associate(band, mask, prev_mask, xy, prev_xy, max_dist: float = MAX_DIST) -> np.ndarray:
    """Links of the new scan's detections to the previous scan's.

    Args:
        band: ``(N, w)`` the new scan's attention weights (row ``n`` over the previous scan's cutouts
            ``n - w//2 .. n + w//2``, :meth:`detector.nets.models.DrSpaam.forward`), or None (the first scan of a
            stream: no links).
        mask: ``(N,)`` int, the new scan's instance mask (``k + 1``: the point voted for detection ``k``; 0: none).
        prev_mask: ``(N,)`` the previous scan's, or None (it was not post-processed: no links).
        xy: ``(K, 2)`` the new detections; ``prev_xy``: ``(K', 2)`` the previous scan's.
        max_dist: the largest distance of a link (m).

    Returns:
        ``(K,)`` int64: for each new detection the row of the previous detection it continues, or -1.
    """
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    links = np.full(len(xy), -1, np.int64)
    if band is None or prev_mask is None or not len(xy):
        return links
    band = np.asarray(band)
    mask, prev_mask = np.asarray(mask).reshape(-1), np.asarray(prev_mask).reshape(-1)
    prev_xy = np.asarray(prev_xy, np.float64).reshape(-1, 2)
    N, w = band.shape
    if mask.shape != (N,) or prev_mask.shape != (N,):
        raise ValueError(f"associate: band {band.shape} and masks {mask.shape}, {prev_mask.shape} disagree")
    if not len(prev_xy):
        return links
    hw = w // 2
    # the template cutout each point attends to most (band columns beyond the scan carry weight 0)
    target = np.clip(np.arange(N) + np.argmax(band, axis=1) - hw, 0, N - 1)
    prev_of_point = prev_mask[target] - 1                                    # -1: no previous detection
    choice = np.full(len(xy), -1, np.int64)
    dist = np.linalg.norm(xy[:, None, :] - prev_xy[None, :, :], axis=-1)     # (K, K')
    for k in range(len(xy)):
        votes = prev_of_point[(mask == k + 1) & (prev_of_point >= 0)]
        if not votes.size:
            continue
        counts = np.bincount(votes, minlength=len(prev_xy))
        best = np.flatnonzero(counts == counts.max())
        p = int(best[np.argmin(dist[k, best])])
        if dist[k, p] < max_dist:
            choice[k] = p
    # one new detection per previous one: the nearest
    for p in np.unique(choice[choice >= 0]):
        ks = np.flatnonzero(choice == p)
        links[ks[np.argmin(dist[ks, p])]] = p
    return links
