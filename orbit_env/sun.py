"""The Sun's position: the Astronomical Almanac's low-precision solar coordinates.

The elements of :mod:`orbit_env` are referred to the Earth-centred inertial frame of the
**mean equator and equinox of J2000** (EME2000). The Sun's geocentric position in it at
``n`` days from J2000.0 (2000-01-01 12:00 TT) is, after the Astronomical Almanac (section C,
"Low-precision formulas for the Sun", about 0.01 deg from 1950 to 2050):

* mean longitude ``L = 280.460 + 0.9856474 n`` [deg] (aberration included), mean anomaly
  ``g = 357.528 + 0.9856003 n`` [deg];
* ecliptic longitude ``lambda = L + 1.915 sin g + 0.020 sin 2g`` [deg] (latitude 0), referred
  to the mean equinox of date, and distance ``R = 1.00014 - 0.01671 cos g - 0.00014 cos 2g``
  [AU];
* the longitude is carried to the equinox of J2000 by the general precession in longitude,
  ``lambda_2000 = lambda - 1.3970 T`` [deg] (``T = n / 36525``, Meeus, *Astronomical
  Algorithms*, ch. 25), and rotated into the equator with the J2000 obliquity
  ``23.439291`` deg.

UTC is taken as TT (they differ by about 69 s, in which the Sun moves 0.0008 deg).
"""

from __future__ import annotations

import datetime as _dt
import math

import numpy as np
from numba import njit

#: Astronomical unit [km] (IAU 2012).
AU_KM = 149_597_870.7
#: Nominal solar radius [km] (IAU 2015 Resolution B3).
R_SUN_KM = 695_700.0
#: J2000.0 epoch, 2000-01-01 12:00:00 (TT, here UTC).
J2000 = _dt.datetime(2000, 1, 1, 12, 0, 0, tzinfo=_dt.timezone.utc)
#: Years over which the low-precision formulas hold to about 0.01 deg.
VALID_YEARS = (1950, 2050)
_OBLIQUITY_J2000_DEG = 23.439291


#: The instants between which the solar coordinates hold: 1950-01-01 and 2050-01-01, 00:00 UTC.
VALID_RANGE_UTC = tuple(_dt.datetime(year, 1, 1, tzinfo=_dt.timezone.utc) for year in VALID_YEARS)


def _utc_datetime(epoch_utc: str, name: str) -> _dt.datetime:
    """The UTC instant of an ISO 8601 date-time (another time zone converted, a naive string
    read as UTC), checked to lie in :data:`VALID_RANGE_UTC`."""
    if not isinstance(epoch_utc, str):
        raise ValueError(f"{name} must be an ISO 8601 UTC string such as '2024-03-20T03:06:00Z', "
                         f"got {epoch_utc!r}")
    try:
        when = _dt.datetime.fromisoformat(epoch_utc.strip().replace("Z", "+00:00"))
    except ValueError:
        raise ValueError(f"{name} must be an ISO 8601 UTC string such as '2024-03-20T03:06:00Z', "
                         f"got {epoch_utc!r}") from None
    when = when.replace(tzinfo=_dt.timezone.utc) if when.tzinfo is None else when.astimezone(_dt.timezone.utc)
    if not VALID_RANGE_UTC[0] <= when < VALID_RANGE_UTC[1]:
        raise ValueError(f"{name} must lie in {VALID_YEARS[0]}-{VALID_YEARS[1]} UTC (where the solar "
                         f"coordinates hold to 0.01 deg), got {epoch_utc!r}")
    return when


def parse_epoch_utc(epoch_utc: str, name: str = "epoch_utc") -> float:
    """Days from J2000.0 of an ISO 8601 UTC date-time (``"2024-03-20T03:06:00Z"``).

    A time zone other than UTC is converted; a naive string is read as UTC.

    Raises:
        ValueError: not a string, not ISO 8601, or outside :data:`VALID_RANGE_UTC` (named).
    """
    return (_utc_datetime(epoch_utc, name) - J2000).total_seconds() / 86_400.0


def canonical_epoch(epoch_utc: str, name: str = "epoch_utc") -> str:
    """The one spelling of an instant: ``YYYY-MM-DDTHH:MM:SS.ffffffZ`` in UTC, so that
    ``"...Z"``, ``"...+00:00"``, another zone or a naive string of the same instant are
    equal (and name the same reference).

    Raises:
        ValueError: as :func:`parse_epoch_utc`.
    """
    return _utc_datetime(epoch_utc, name).isoformat(timespec="microseconds").replace("+00:00", "Z")


def check_epoch_span(epoch_utc: str, duration_s: float, name: str = "epoch_utc") -> None:
    """Refuses a flight of ``duration_s`` from ``epoch_utc`` that ends past
    :data:`VALID_RANGE_UTC` (the Sun formula would be used where it does not hold)."""
    end = _utc_datetime(epoch_utc, name) + _dt.timedelta(seconds=float(duration_s))
    if end > VALID_RANGE_UTC[1]:
        raise ValueError(f"{name} {epoch_utc!r} plus tof_s ends at {end.isoformat().replace('+00:00', 'Z')}, past "
                         f"{VALID_YEARS[1]}-01-01 UTC (where the solar coordinates stop holding to 0.01 deg)")


def shift_epoch(epoch_utc: str, seconds: float) -> str:
    """``epoch_utc`` moved by ``seconds``, as an ISO 8601 UTC string to the microsecond."""
    when = J2000 + _dt.timedelta(days=parse_epoch_utc(epoch_utc)) + _dt.timedelta(seconds=float(seconds))
    return when.isoformat(timespec="microseconds").replace("+00:00", "Z")


@njit(cache=True, error_model="numpy")
def _ecliptic_of_date(days):
    """The Almanac's apparent ecliptic longitude of date [rad] and distance [AU] at ``days``."""
    deg = math.pi / 180.0
    g = (357.528 + 0.9856003 * days) * deg
    lam = (280.460 + 0.9856474 * days + 1.915 * math.sin(g) + 0.020 * math.sin(2.0 * g)) * deg
    return lam, 1.00014 - 0.01671 * math.cos(g) - 0.00014 * math.cos(2.0 * g)


@njit(cache=True, error_model="numpy")
def sun_position_km(days):
    """Geocentric Sun ``(x, y, z)`` [km] in EME2000 at ``days`` from J2000.0."""
    lam_of_date, dist_au = _ecliptic_of_date(days)
    lam = lam_of_date - 1.3970 * days / 36525.0 * (math.pi / 180.0)
    dist = dist_au * AU_KM
    eps = _OBLIQUITY_J2000_DEG * (math.pi / 180.0)
    return (dist * math.cos(lam), dist * math.cos(eps) * math.sin(lam), dist * math.sin(eps) * math.sin(lam))


def sun_position(epoch_utc: str, t_s: float | np.ndarray = 0.0) -> np.ndarray:
    """Geocentric Sun position [km] in EME2000, ``t_s`` seconds after ``epoch_utc``:
    ``(3,)``, or ``(n, 3)`` for an array of times."""
    days = parse_epoch_utc(epoch_utc)
    t = np.asarray(t_s, dtype=float)
    out = np.array([sun_position_km(days + ti / 86_400.0) for ti in np.ravel(t)])
    return out[0] if t.ndim == 0 else out


def sun_of_date(days: float) -> tuple[float, float, float, float]:
    """Apparent ecliptic longitude [deg], right ascension [deg] and declination [deg] of the Sun
    referred to the *equinox of date*, and its distance [AU] (the Almanac's formulas before the
    reduction to J2000: what almanacs tabulate)."""
    lam, dist = _ecliptic_of_date(days)
    eps = math.radians(23.439 - 0.0000004 * days)
    ra = math.atan2(math.cos(eps) * math.sin(lam), math.cos(lam))
    dec = math.asin(math.sin(eps) * math.sin(lam))
    return math.degrees(lam) % 360.0, math.degrees(ra) % 360.0, math.degrees(dec), dist
