"""Clean options: one typed dataclass and its defaults constant, shared by the API and CLI."""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

from .errors import OptionError

RESAMPLE_METHODS = ("slerp", "bezier")
#: Euler filter modes (see ``pipeline.core.euler_auto``); True/False are accepted as always/off
EULER_FILTER_MODES = ("auto", "always", "off")
STEP_MODES = ("hold", "interpolate")


@dataclass(frozen=True)
class CleanOptions:
    #: None (keep keys), "slerp" or "bezier": resample every channel on a uniform grid.
    resample: str | None = None
    #: grid rate for ``resample`` in samples per second; None = the format's default
    #: (glTF: 30, USD: the stage's timeCodesPerSecond, i.e. one sample per time code).
    fps: float | None = None
    #: fix quaternion sign flips (shortest-path rule).
    fix_flips: bool = True
    #: Euler curves (USD rotate ops): "auto" unrolls representation artefacts (wraps such as
    #: 179 -> -179) and keeps authored turns (0 -> 1440 between two keys); "always" unrolls
    #: every step to the nearest equivalent angles; "off" keeps every angle. True/False are
    #: accepted as "always"/"off" and stored as those strings.
    euler_filter: str = "auto"
    #: normalize non-unit quaternion keys.
    normalize: bool = True
    #: STEP channels under ``resample``: "hold" keeps step semantics, "interpolate" slerps.
    step: str = "hold"
    #: glTF: write normalized-integer rotation outputs as float instead of re-quantizing.
    output_float: bool = False
    #: animated matrices: insert keys where component-wise interpolation shrinks the object.
    fix_matrices: bool = True
    #: USD splines under ``resample``: write time samples and remove the spline (default:
    #: a spline stays a spline, cleaned knot by knot).
    spline_to_samples: bool = False
    #: None (keep every key) or a tolerance: keep the fewest keys whose playback stays within
    #: it of the input's, e.g. "0.05deg", "1e-3rad" or a number of degrees (see pipeline.reduce).
    reduce: str | float | None = None
    #: glTF: write the reduced channels as CUBICSPLINE (tangents of the C1 spherical Bezier of
    #: the kept keys), keys chosen for that playback; needs ``reduce``.
    cubic: bool = False
    #: degrees: a resampled channel whose playback moves by more than this gets a
    #: ``resample_error`` warning (``resample_error_deg`` is reported either way).
    max_resample_error: float = 1.0

    def __post_init__(self):
        if self.resample not in (None, *RESAMPLE_METHODS):
            raise OptionError(f"Expected `resample` to be one of {RESAMPLE_METHODS} or None, "
                              f"got {self.resample!r}")
        if self.fps is not None:
            try:
                fps = float(self.fps)
            except (TypeError, ValueError):
                raise OptionError(f"Expected `fps` to be a positive number, got {self.fps!r}")
            if not (fps > 0 and fps < 1e6):
                raise OptionError(f"Expected `fps` to be a positive number below 1e6, got {self.fps!r}")
            object.__setattr__(self, "fps", fps)
        ef = self.euler_filter
        if ef is True or ef is False:
            object.__setattr__(self, "euler_filter", "always" if ef else "off")
        elif not (isinstance(ef, str) and ef in EULER_FILTER_MODES):
            raise OptionError(f"Expected `euler_filter` to be one of {EULER_FILTER_MODES} "
                              f"(or True/False for always/off), got {ef!r}")
        try:
            mre = float(self.max_resample_error)
        except (TypeError, ValueError):
            raise OptionError(f"Expected `max_resample_error` to be an angle in degrees, got "
                              f"{self.max_resample_error!r}")
        if not mre >= 0:
            raise OptionError(f"Expected `max_resample_error` to be >= 0 degrees, got "
                              f"{self.max_resample_error!r}")
        object.__setattr__(self, "max_resample_error", mre)
        if self.step not in STEP_MODES:
            raise OptionError(f"Expected `step` to be one of {STEP_MODES}, got {self.step!r}")
        if self.reduce is not None:
            from .lengths import is_length, parse_length
            if is_length(self.reduce):        # 0.5mm: vertices in world space (pipeline.world)
                parse_length(self.reduce)
                if self.cubic:
                    raise OptionError("`cubic` is for an angle `reduce`; a length tolerance "
                                      "keeps each channel's own interpolation")
            else:
                from .units import parse_angle
                parse_angle(self.reduce)      # one-line OptionError for a bad value
            if self.resample is not None:
                raise OptionError("`reduce` keeps a subset of the keys and `resample` makes new "
                                  "ones: give one of them")
        if self.cubic and self.reduce is None:
            raise OptionError("`cubic` writes the keys `reduce` keeps as CUBICSPLINE: it needs "
                              "`reduce` (e.g. 0.05deg)")
        if self.resample is None:
            if self.fps is not None:
                raise OptionError("`fps` is the grid rate of a resample: it needs `resample` "
                                  "(slerp or bezier)")
            if self.spline_to_samples:
                raise OptionError("`spline_to_samples` says what a resample does to splines: "
                                  "it needs `resample` (slerp or bezier)")
            if self.step != "hold":
                raise OptionError(f"`step` {self.step!r} says how STEP channels are resampled: "
                                  f"it needs `resample` (slerp or bezier)")

    def check_format(self, fmt: str) -> None:
        """Refuse options that do nothing for files of format ``fmt`` ("gltf", "usd")."""
        if self.output_float and fmt != "gltf":
            raise OptionError(f"`output_float` is for glTF files (quantized rotation outputs); "
                              f"a {fmt} file has none")
        if self.cubic and fmt != "gltf":
            raise OptionError(f"`cubic` writes glTF CUBICSPLINE samplers; {fmt} rotations "
                              f"play linear, use `reduce` alone")

    @property
    def reduce_length(self) -> str | None:
        """The ``reduce`` tolerance when it is a length (``"0.5mm"``, ``"2u"``), else None."""
        if self.reduce is None:
            return None
        from .lengths import is_length
        return self.reduce if is_length(self.reduce) else None

    @property
    def reduce_tol(self) -> float | None:
        """The ``reduce`` tolerance in radians (None when off or a length)."""
        if self.reduce is None or self.reduce_length is not None:
            return None
        from .units import parse_angle
        return parse_angle(self.reduce)

    @classmethod
    def from_kwargs(cls, **kwargs) -> "CleanOptions":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise OptionError(f"unknown clean option(s) {', '.join(unknown)}; expected some of "
                              f"{', '.join(sorted(names))}")
        return cls(**kwargs)

    def replace(self, **kw) -> "CleanOptions":
        return replace(self, **kw)


DEFAULTS = CleanOptions()
