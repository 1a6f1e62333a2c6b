"""The distortion model a calibration estimates, chosen by the data.

:class:`LensModel`: ``k1k2`` (radial k1, k2), ``k1k2p`` (+ tangential p1, p2), ``full``
(+ k3: OpenCV's 5-term plumb_bob) and ``rational`` (+ k4, k5, k6, only when asked for).

:func:`choose_model` starts from ``k1k2`` and adds p1, p2, then k3, only when the held-out
reprojection error (:func:`held_out_error`: leave one view out, calibrate on the others,
solvePnP the left-out view with those intrinsics; up to :data:`MAX_FOLDS` views left out in
turn) drops by at least :data:`MIN_GAIN`. What the
views cannot determine is not tried: tangential terms need :data:`MIN_VIEWS_TANGENTIAL`
views, k3 needs :data:`MIN_VIEWS_K3` views whose points reach :data:`MIN_REACH_K3` of the
image's half-diagonal (k3 is the r^6 term: without points far from the centre it trades
against the focal length). :func:`parameter_std` and :func:`uncertainty_warnings` give the
per-parameter standard deviations (``cv2.calibrateCameraExtended``) and warn where one is
above :data:`UNCERTAIN_FRACTION` of its value.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from stereofas_ros.errors import CalibrationError

MIN_GAIN = 0.02  # a term is added when the held-out error drops by at least 2 %
MIN_VIEWS_TANGENTIAL = 5
MIN_VIEWS_K3 = 8
MIN_REACH_K3 = 0.7  # of the half-diagonal
UNCERTAIN_FRACTION = 0.5  # a std above half a parameter's value is a warning
CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
# a fold starts from the fit on all views: a few iterations converge
_FOLD_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 6, 1e-6)
MAX_FOLDS = 10  # views left out in turn, spread over the views (cost: a calibration each)
# the order of cv2.calibrateCameraExtended's stdDeviationsIntrinsics
STD_NAMES = ('fx', 'fy', 'cx', 'cy', 'k1', 'k2', 'p1', 'p2', 'k3', 'k4', 'k5', 'k6')


class LensModel(enum.Enum):
    """The distortion terms estimated (``--model``); the others are held at 0."""

    K1K2 = 'k1k2'
    K1K2P = 'k1k2p'
    FULL = 'full'
    RATIONAL = 'rational'

    @property
    def flags(self) -> int:
        """The ``cv2.calibrateCamera`` flags of the model."""
        return {LensModel.K1K2: cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST,
                LensModel.K1K2P: cv2.CALIB_FIX_K3,
                LensModel.FULL: 0,
                LensModel.RATIONAL: cv2.CALIB_RATIONAL_MODEL}[self]

    @property
    def terms(self) -> tuple[str, ...]:
        """The distortion coefficients estimated."""
        return {LensModel.K1K2: ('k1', 'k2'), LensModel.K1K2P: ('k1', 'k2', 'p1', 'p2'),
                LensModel.FULL: ('k1', 'k2', 'p1', 'p2', 'k3'),
                LensModel.RATIONAL: ('k1', 'k2', 'p1', 'p2', 'k3', 'k4', 'k5', 'k6')}[self]


AUTO_CHAIN = (LensModel.K1K2, LensModel.K1K2P, LensModel.FULL)
"""The models :func:`choose_model` tries, in order (rational only when forced)."""


def parse_model(text: str | LensModel | None) -> LensModel | None:
    """A forced model from its name (``k1k2|k1k2p|full|rational``); None / 'auto': chosen."""
    if text is None or text == 'auto':
        return None
    if isinstance(text, LensModel):
        return text
    try:
        return LensModel(text)
    except ValueError:
        raise CalibrationError(f'expected a distortion model in'
                               f' {["auto"] + [m.value for m in LensModel]}, got {text!r}'
                               ) from None


@dataclass(frozen=True)
class ModelChoice:
    """The model used, whether it was ``forced``, why (``reason``), the held-out RMS
    reprojection error (px) of each model tried (``held_out_px``, by name) and the terms
    left out because the views cannot determine them (``unobservable``, with why)."""

    model: LensModel
    forced: bool
    reason: str
    held_out_px: Mapping[str, float] = field(default_factory=dict)
    unobservable: Mapping[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """For summary.yaml."""
        return {'chosen': self.model.value, 'forced': self.forced, 'reason': self.reason,
                'held_out_px': {k: round(v, 5) for k, v in self.held_out_px.items()},
                'not_determined': dict(self.unobservable)}


def calibrate(obj: Sequence[np.ndarray], img: Sequence[np.ndarray], size: tuple[int, int],
              flags: int, K: np.ndarray | None = None, D: np.ndarray | None = None,
              criteria: tuple[int, int, float] = CRITERIA) -> Any:
    """``cv2.calibrateCameraExtended`` (its tuple) with a finite result, else
    :class:`CalibrationError`. ``K``, ``D``: a start (with ``CALIB_USE_INTRINSIC_GUESS``)."""
    try:
        out = cv2.calibrateCameraExtended(list(obj), list(img), size, K, D, flags=flags,
                                          criteria=criteria)
    except cv2.error as exc:
        raise CalibrationError(f'expected cv2.calibrateCamera to converge, got: '
                               f'{exc.msg.strip()}') from None
    rms, K, D = out[0], out[1], out[2]
    if not (np.isfinite(rms) and np.all(np.isfinite(K)) and np.all(np.isfinite(D))
            and K[0, 0] > 0 and K[1, 1] > 0):
        raise CalibrationError(f'expected a finite calibration, got rms={rms}, K={K.ravel()}')
    return out


def held_out_error(obj: Sequence[np.ndarray], img: Sequence[np.ndarray],
                   size: tuple[int, int], model: LensModel, K: np.ndarray, D: np.ndarray,
                   extra_flags: int = 0) -> float:
    """Leave-one-view-out RMS reprojection error (px) of ``model``: each view in turn (at
    most :data:`MAX_FOLDS`, spread evenly over the views) is left out, the camera
    calibrated on the others (from ``K``, ``D``, the fit on all views), the left-out view's
    pose solved with those intrinsics (solvePnP) and its points reprojected. inf where a
    fold does not converge, or for fewer than 4 views."""
    if len(obj) < 4:
        return math.inf
    flags = model.flags | extra_flags | cv2.CALIB_USE_INTRINSIC_GUESS
    folds = np.unique(np.linspace(0, len(obj) - 1, min(len(obj), MAX_FOLDS)).round()
                      .astype(int))
    sq, count = 0.0, 0
    for v in folds.tolist():
        rest = [k for k in range(len(obj)) if k != v]
        try:  # the plain call: no standard deviations, half the cost
            _, Kv, Dv, _, _ = cv2.calibrateCamera([obj[k] for k in rest],
                                                  [img[k] for k in rest], size, K.copy(),
                                                  D.copy(), flags=flags,
                                                  criteria=_FOLD_CRITERIA)
        except cv2.error:
            return math.inf
        if not (np.all(np.isfinite(Kv)) and np.all(np.isfinite(Dv))):
            return math.inf
        o = np.asarray(obj[v], np.float64).reshape(-1, 3)
        p = np.asarray(img[v], np.float64).reshape(-1, 2)
        ok, rv, tv = cv2.solvePnP(o, p, Kv, Dv)
        if not ok:
            return math.inf
        proj, _ = cv2.projectPoints(o, rv, tv, Kv, Dv)
        d = proj.reshape(-1, 2) - p
        sq += float(np.sum(d * d))
        count += len(p)
    return math.sqrt(sq / count)


def radial_reach(points: Sequence[np.ndarray], size: tuple[int, int]) -> float:
    """The largest distance of a point of ``points`` (each (N, 2) px) from the image centre,
    over the half-diagonal of the ``size`` (width, height) image."""
    w, h = size
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    r = max(float(np.linalg.norm(np.asarray(p, np.float64).reshape(-1, 2) - c, axis=1).max())
            for p in points)
    return r / math.hypot(w / 2.0, h / 2.0)


def unobservable_terms(views: int, reach: float) -> dict[str, str]:
    """The distortion terms ``views`` views whose points reach ``reach`` of the image's
    half-diagonal cannot determine, with why."""
    out = {}
    if views < MIN_VIEWS_TANGENTIAL:
        out['p1, p2'] = f'{views} views, tangential terms need at least {MIN_VIEWS_TANGENTIAL}'
    if views < MIN_VIEWS_K3:
        out['k3'] = f'{views} views, k3 needs at least {MIN_VIEWS_K3}'
    elif reach < MIN_REACH_K3:
        out['k3'] = (f'the points reach {reach:.0%} of the half-diagonal, k3 needs'
                     f' {MIN_REACH_K3:.0%}')
    return out


def determinable_models(unobservable: Mapping[str, str]) -> list[LensModel]:
    """The models of :data:`AUTO_CHAIN` whose terms are not among the ``unobservable`` ones
    (see :func:`unobservable_terms`), simplest first."""
    return [m for m in AUTO_CHAIN
            if not (m is LensModel.K1K2P and 'p1, p2' in unobservable)
            and not (m is LensModel.FULL and 'k3' in unobservable)]


def choose_model(obj: Sequence[np.ndarray], img: Sequence[np.ndarray],
                 size: tuple[int, int], forced: LensModel | None = None, extra_flags: int = 0,
                 known: Mapping[LensModel, Any] | None = None) -> tuple[ModelChoice, Any]:
    """The distortion model for these views and its ``cv2.calibrateCameraExtended`` tuple on
    all of them. ``forced``: that model (its held-out error is reported). Otherwise the
    models of :data:`AUTO_CHAIN` that the views can determine (:func:`unobservable_terms`),
    each added only when its held-out error is below ``1 - MIN_GAIN`` x the current one's.
    obj / img: per view (N, 1, 3) / (N, 1, 2) float32; known: fits already made on these
    views with these flags, by model."""
    fits: dict[LensModel, Any] = dict(known or {})
    held: dict[str, float] = {}

    def fit(model: LensModel) -> Any:
        if model not in fits:
            fits[model] = calibrate(obj, img, size, model.flags | extra_flags)
        held[model.value] = held_out_error(obj, img, size, model, fits[model][1],
                                           fits[model][2], extra_flags)
        return fits[model]

    if forced is not None:
        out = fit(forced)
        return ModelChoice(forced, True, f'{forced.value} forced (--model / model)',
                           held), out
    unobs = unobservable_terms(len(obj), radial_reach(img, size))
    chain = determinable_models(unobs)
    current = chain[0]
    fit(current)
    steps = [f'{current.value}: held-out {held[current.value]:.4f} px']
    for m in chain[1:]:
        fit(m)
        gain = 1.0 - held[m.value] / held[current.value] if held[current.value] > 0 else 0.0
        if math.isfinite(held[m.value]) and gain >= MIN_GAIN:
            steps.append(f'{m.value}: {held[m.value]:.4f} px ({gain:.1%} lower, taken)')
            current = m
        else:
            steps.append(f'{m.value}: {held[m.value]:.4f} px (not {MIN_GAIN:.0%} lower than'
                         f' {current.value})')
    steps += [f'{t} not determined: {why}' for t, why in unobs.items()]
    reason = (f'{current.value} chosen by the leave-one-view-out error; ' + '; '.join(steps))
    return ModelChoice(current, False, reason, held, unobs), fits[current]


def joint_flags(first: LensModel, second: LensModel) -> int:
    """The ``cv2.stereoCalibrate`` flags of a joint refinement of two cameras' intrinsics.
    Its flags apply to both cameras, so a term is held (at 0) only if neither camera's model
    estimates it (holding a term that one camera needs, e.g. the RGB lens's tangential
    terms, would bend that camera's model); the rational terms move only if both cameras
    estimate them."""
    terms = set(first.terms) | set(second.terms)
    both = set(first.terms) & set(second.terms)
    flags = 0
    if 'p1' not in terms:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    if 'k3' not in terms:
        flags |= cv2.CALIB_FIX_K3
    if LensModel.RATIONAL in (first, second):
        flags |= cv2.CALIB_RATIONAL_MODEL
        if 'k4' not in both:
            flags |= cv2.CALIB_FIX_K4 | cv2.CALIB_FIX_K5 | cv2.CALIB_FIX_K6
    return flags


def parameter_std(model: LensModel, std_intrinsics: np.ndarray, extra_flags: int = 0
                  ) -> dict[str, float]:
    """Standard deviation of each estimated parameter (fx, fy, cx, cy and the model's
    terms) from ``cv2.calibrateCameraExtended``'s ``stdDeviationsIntrinsics``."""
    std = np.asarray(std_intrinsics, np.float64).ravel()
    names = ['fx', 'fy', 'cx', 'cy'] + list(model.terms)
    if extra_flags & cv2.CALIB_FIX_PRINCIPAL_POINT:
        names.remove('cx')
        names.remove('cy')
    return {n: float(std[STD_NAMES.index(n)]) for n in names if STD_NAMES.index(n) < std.size}


def uncertainty_warnings(values: Mapping[str, float], std: Mapping[str, float],
                         fraction: float = UNCERTAIN_FRACTION) -> list[str]:
    """A warning for each parameter whose standard deviation is above ``fraction`` of its
    absolute value (it is not determined by the views)."""
    out = []
    for name, s in std.items():
        v = values.get(name, 0.0)
        if not math.isfinite(s) or s > fraction * abs(v):
            out.append(f'{name} = {v:.4g} +- {s:.2g}: uncertainty above {fraction:.0%} of its'
                       ' value (not determined by these views)')
    return out
