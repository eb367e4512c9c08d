"""Frames: the mission NED frame and each vehicle's own local NED frame.

Mission frame: NED metres about ``flight.origin`` (lat, lon in degrees, alt in m AMSL),
tangent plane at the origin (pymap3d, WGS-84). Vehicle frame: the vehicle's LOCAL_POSITION_NED,
whose origin is its EKF origin (GPS_GLOBAL_ORIGIN; on PX4 the home at boot). Local frames of
different vehicles never agree; the bridge measures each vehicle's origin and converts:

    p_mission = R_i p_local + o_i,    p_local = R_i^T (p_mission - o_i)

where o_i (3,) = geodetic2ned(origin_i; mission origin) and R_i is the rotation between the two
tangent planes (a few microradians over a few hundred metres; computed, not assumed).
Velocities and accelerations rotate with R_i only.
"""
from __future__ import annotations

import numpy as np
import pymap3d


class MissionFrame:
    """NED about a geodetic origin (lat_deg, lon_deg, alt_m AMSL)."""

    def __init__(self, lat: float, lon: float, alt: float):
        self.lat, self.lon, self.alt = float(lat), float(lon), float(alt)

    def ned(self, lat, lon, alt) -> np.ndarray:
        """Geodetic -> mission NED (3,) metres."""
        return np.array(pymap3d.geodetic2ned(lat, lon, alt, self.lat, self.lon, self.alt), dtype=float)

    def geodetic(self, ned) -> tuple[float, float, float]:
        n, e, d = (float(v) for v in ned)
        lat, lon, alt = pymap3d.ned2geodetic(n, e, d, self.lat, self.lon, self.alt)
        return float(lat), float(lon), float(alt)

    def local_frame(self, lat: float, lon: float, alt: float) -> "LocalFrame":
        return LocalFrame(self, lat, lon, alt)


class LocalFrame:
    """One vehicle's local NED frame with origin (lat, lon, alt) seen from a MissionFrame."""

    def __init__(self, mission: MissionFrame, lat: float, lon: float, alt: float):
        self.origin_geodetic = (float(lat), float(lon), float(alt))
        self.offset = mission.ned(lat, lon, alt)                     # o_i (3,) m
        # R_i: columns are the local N, E, D unit vectors expressed in the mission frame
        # (difference of the two tangent planes' ECEF bases).
        self.R = _ned_basis(mission.lat, mission.lon).T @ _ned_basis(lat, lon)

    def to_mission(self, p_local) -> np.ndarray:
        return self.R @ np.asarray(p_local, dtype=float) + self.offset

    def vec_to_mission(self, v_local) -> np.ndarray:
        return self.R @ np.asarray(v_local, dtype=float)

    def to_local(self, p_mission) -> np.ndarray:
        return self.R.T @ (np.asarray(p_mission, dtype=float) - self.offset)

    def vec_to_local(self, v_mission) -> np.ndarray:
        return self.R.T @ np.asarray(v_mission, dtype=float)


def _ned_basis(lat_deg: float, lon_deg: float) -> np.ndarray:
    """3x3 matrix whose columns are the N, E, D unit vectors at (lat, lon) in ECEF."""
    la, lo = np.radians(lat_deg), np.radians(lon_deg)
    sl, cl, so, co = np.sin(la), np.cos(la), np.sin(lo), np.cos(lo)
    n = np.array([-sl * co, -sl * so, cl])
    e = np.array([-so, co, 0.0])
    d = np.array([-cl * co, -cl * so, -sl])
    return np.stack([n, e, d], axis=1)
