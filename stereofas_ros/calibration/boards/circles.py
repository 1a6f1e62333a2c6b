"""Circle (ring) centres: sub-pixel blob candidates, OpenCV's grid finders on them and on the
image (its blob detector), and the perspective-bias (eccentricity) correction of the
centroids."""

from __future__ import annotations

import math

import cv2
import numpy as np

from stereofas_ros.calibration.boards.ordering import transpose_labels


def circle_candidates(g: np.ndarray, win: int, min_area: float, max_area: float,
                       grow: int = 3) -> np.ndarray:
    """Dark blobs of a [0, 1] image; returns (M, 2) float32 sub-pixel centres.

    The image is normalised locally (paper = local max, ink = local min over ``win`` pixels,
    so uneven lighting cancels) to a darkness n (0 paper, 1 ink) and thresholded at half
    contrast. A blob's centre is the first moment of n over the blob grown by ``grow``
    pixels: n is linear in the image, so this is the centroid of the blob's ink area, exact
    for a pixel-integrated (box-filtered) image and unaffected by a symmetric blur, for discs
    and rings alike (a ring's hole has n = 0).
    """
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (win, win))
    hi = cv2.blur(cv2.dilate(g, k), (win, win))
    lo = cv2.blur(cv2.erode(g, k), (win, win))
    contrast = hi - lo
    p1, p99 = np.percentile(g, (1, 99))
    strong = contrast > max(0.25 * float(p99 - p1), 0.04)
    n = (hi - g) / np.maximum(contrast, 1e-6)
    mask = (n > 0.5) & strong
    nlab, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if nlab <= 1:
        return np.zeros((0, 2), np.float32)
    h, wd = g.shape
    x0, y0, bw, bh, area = (stats[:, i] for i in range(5))
    fill = area / np.maximum(bw * bh, 1)
    aspect = np.maximum(bw, bh) / np.maximum(np.minimum(bw, bh), 1)
    keep = ((area >= min_area) & (area <= max_area) & (fill > 0.2) & (aspect < 5)
            & (x0 > grow) & (y0 > grow) & (x0 + bw < wd - grow) & (y0 + bh < h - grow))
    keep[0] = False
    idx = np.nonzero(keep)[0]
    if idx.size == 0:
        return np.zeros((0, 2), np.float32)
    lut = np.where(keep, np.arange(nlab), 0).astype(np.float32)
    kept = lut[lab]
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))
    region = cv2.dilate(kept, disk).astype(np.int64)
    # where grown blobs overlap (circles less than 2 grow apart: small, foreshortened
    # asymmetric grids), a pixel goes to the nearest blob, not to the larger label
    lowest = cv2.erode(np.where(kept > 0, kept, np.float32(nlab)), disk)
    overlap = (lowest < nlab) & (lowest != region)
    if np.any(overlap):
        _, near = cv2.distanceTransformWithLabels((kept == 0).astype(np.uint8), cv2.DIST_L2,
                                                  5, labelType=cv2.DIST_LABEL_CCOMP)
        to_blob = np.zeros(int(near.max()) + 1, np.int64)
        to_blob[near[kept > 0]] = kept[kept > 0].astype(np.int64)
        region = np.where(overlap, to_blob[near], region)
    region = region.ravel()
    w = np.clip(n, -0.5, 1.5).astype(np.float64).ravel()
    ys, xs = np.divmod(np.arange(h * wd), wd)
    sw = np.bincount(region, weights=w, minlength=nlab)
    sx = np.bincount(region, weights=w * xs, minlength=nlab)
    sy = np.bincount(region, weights=w * ys, minlength=nlab)
    idx = idx[sw[idx] > 0]
    return np.stack([sx[idx] / sw[idx], sy[idx] / sw[idx]], axis=1).astype(np.float32)


def _conic_centre_area(Hinv: np.ndarray, cx: float, cy: float, r: float
                       ) -> tuple[np.ndarray, float]:
    """Centre (2,) and area of the image of the circle (cx, cy, r) under the homography
    whose inverse is ``Hinv`` (image -> board)."""
    C = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [-cx, -cy, cx * cx + cy * cy - r * r]])
    Ci = Hinv.T @ C @ Hinv
    A, b, c = Ci[:2, :2], Ci[:2, 2], Ci[2, 2]
    centre = -np.linalg.solve(A, b)
    kappa = float(b @ np.linalg.solve(A, b) - c)
    det = float(np.linalg.det(A))
    area = math.pi * abs(kappa) / math.sqrt(abs(det)) if det != 0 else 0.0
    return centre, area


def correct_eccentricity(obj_xy: np.ndarray, points: np.ndarray, radius: float,
                         inner_radius: float | None = None, iterations: int = 3
                         ) -> np.ndarray:
    """Remove the perspective bias of circle (ring) centroids.

    A tilted circle images to an ellipse whose centre is not the image of the circle's
    centre (by ~0.1-0.3 px for typical boards). With the board -> image homography fitted to
    the centroids, each circle's ellipse (a ring: the area centroid of its annulus) is
    predicted, and the predicted offset from the projected centre is subtracted; a few
    iterations converge. Lens distortion only enters through the local fit (second order).

    obj_xy: (N, 2) board points (metres); points: (N, 2) measured centroids (pixels).
    Returns (N, 2) float32 corrected points.
    """
    obj = np.asarray(obj_xy, np.float64)
    meas = np.asarray(points, np.float64)
    cur = meas.copy()
    for _ in range(iterations):
        H, _ = cv2.findHomography(obj, cur, 0)
        if H is None:
            return meas.astype(np.float32)
        Hinv = np.linalg.inv(H)
        proj = cv2.perspectiveTransform(obj.reshape(-1, 1, 2), H).reshape(-1, 2)
        pred = np.empty_like(proj)
        for k, (cx, cy) in enumerate(obj):
            co, ao = _conic_centre_area(Hinv, cx, cy, radius)
            if inner_radius:
                ci, ai = _conic_centre_area(Hinv, cx, cy, inner_radius)
                co = (ao * co - ai * ci) / (ao - ai) if ao > ai else co
            pred[k] = co
        cur = meas - (pred - proj)
    return cur.astype(np.float32)


def find_circle_grids(centres: np.ndarray, size: tuple[int, int], asymmetric: bool
                      ) -> list[np.ndarray]:
    """OpenCV's circle-grid finders on blob ``centres`` (M, 2) (see :func:`circle_candidates`).

    size: OpenCV's pattern size (columns, rows). The default finder and the clustering one
    (it copes with strong perspective), for a symmetric grid also with the size turned round
    (the clustering finder takes the longer side of the outline for the one with more
    circles, which a foreshortened board can turn round; relabelled here). Returns every
    (cols * rows, 2) float32 grid found, in OpenCV's labelling (not yet canonical, see
    ``canonical_order``, and not checked: a finder can return a broken grid).
    """
    n = size[0] * size[1]
    if len(centres) < n:
        return []
    grid = cv2.CALIB_CB_ASYMMETRIC_GRID if asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    params = cv2.CirclesGridFinderParameters()
    sizes: list[tuple[tuple[int, int], np.ndarray | None]] = [(size, None)]
    if not asymmetric and size[0] != size[1]:
        sizes.append(((size[1], size[0]), transpose_labels(*size)))
    out = []
    for sz, perm in sizes:
        for flags in (grid, grid | cv2.CALIB_CB_CLUSTERING):
            try:
                ok, found = cv2.findCirclesGrid(centres.reshape(-1, 1, 2), sz, flags, None,
                                                params)
            except cv2.error:
                continue
            if ok and found is not None and len(found) == n:
                f = found.reshape(-1, 2).astype(np.float32)
                out.append(f if perm is None else f[perm])
    return out


def blob_detectors(image_shape: tuple[int, int], n: int, dark: bool
                   ) -> list[cv2.SimpleBlobDetector]:
    """OpenCV's blob detectors for ``n`` circles of one polarity (``dark``: dark blobs on
    light paper): one tuned to the image size (blobs from 6 px to half the image's area
    over n, foreshortened to 1:10, any circularity, thresholds 10-245) and OpenCV's default
    one (what a plain ``findCirclesGrid`` uses)."""
    h, w = image_shape
    p = cv2.SimpleBlobDetector_Params()
    p.filterByColor = True
    p.blobColor = 0 if dark else 255
    p.filterByArea = True
    p.minArea = 6.0
    p.maxArea = 0.5 * h * w / n
    p.filterByCircularity = False
    p.filterByInertia = True
    p.minInertiaRatio = 0.1
    p.filterByConvexity = True
    p.minConvexity = 0.8
    p.minDistBetweenBlobs = 2.0
    p.minThreshold = 10
    p.maxThreshold = 245
    p.thresholdStep = 10
    default = cv2.SimpleBlobDetector_Params()
    default.blobColor = p.blobColor
    return [cv2.SimpleBlobDetector_create(p), cv2.SimpleBlobDetector_create(default)]


def opencv_circle_grids(gray_u8: np.ndarray, size: tuple[int, int], asymmetric: bool,
                        dark: bool) -> list[np.ndarray]:
    """OpenCV's ``findCirclesGrid`` on OpenCV's own blob centres: each of
    :func:`blob_detectors` of one polarity (its 200 or 5 n largest blobs), then the default
    and clustering finders (and the turned-round size, see :func:`find_circle_grids`).
    Returns the (cols * rows, 2) float32 grids found, OpenCV's labelling (not checked)."""
    n = size[0] * size[1]
    out = []
    for det in blob_detectors(gray_u8.shape[:2], n, dark):
        keypoints = det.detect(gray_u8)
        if len(keypoints) < n:
            continue
        # a noisy image gives thousands of specks, on which the clustering finder takes
        # minutes: the largest blobs only
        keypoints = sorted(keypoints, key=lambda k: -k.size)[:max(200, 5 * n)]
        centres = np.array([k.pt for k in keypoints], np.float32)
        out.extend(find_circle_grids(centres, size, asymmetric))
    return out


def snap_to(points: np.ndarray, centres: np.ndarray, tol_px: float) -> np.ndarray:
    """Each of ``points`` (N, 2) replaced by the nearest of ``centres`` (M, 2) if that is
    within ``tol_px`` and no other point takes it; (N, 2) float32."""
    out = np.asarray(points, np.float32).copy()
    c = np.asarray(centres, np.float32).reshape(-1, 2)
    if len(c) == 0:
        return out
    d = np.linalg.norm(out[:, None, :] - c[None, :, :], axis=2)
    j = np.argmin(d, axis=1)
    ok = d[np.arange(len(out)), j] < tol_px
    unique = np.bincount(j[ok], minlength=len(c))[j] == 1
    ok &= unique
    out[ok] = c[j[ok]]
    return out
