"""Physical constants of the Earth model (the values the project fixes).

Units are in the names. These are the only place the numbers live; everything else
imports them.
"""

from __future__ import annotations

#: Earth's gravitational parameter [km^3/s^2] (EGM96/WGS-84 value).
MU_KM3_S2: float = 398600.4418
#: Earth's equatorial radius [km] (WGS-84).
R_EARTH_KM: float = 6378.137
#: Second zonal harmonic of the Earth's gravity field [-].
J2: float = 1.08262668e-3
#: Standard gravity used in the rocket equation [m/s^2].
G0_M_S2: float = 9.80665
