"""Frames, rotations and units: the ONLY module that converts between conventions.

Conventions used throughout the project:

* The control world frame is **ENU** (x east, y north, z up) and the body frame is **FLU**
  (x forward, y left, z up), as in the paper (gravity G = [0, 0, m g]).
* PX4 and MAVLink speak **NED** (x north, y east, z down) and **FRD** (x forward, y right, z down).
  Convert at the link edge only, with the functions below.
* Quaternions are always ordered ``[w, x, y, z]`` (Hamilton, scalar first, as MAVLink's
  ``SET_ATTITUDE_TARGET.q``) and a quaternion named ``q_a_b`` rotates vectors from frame ``b``
  into frame ``a``: ``v_a = q_a_b * v_b * q_a_b^-1``. ``q_ned_frd`` is what PX4 calls the
  vehicle attitude; ``q_enu_flu`` is the paper's R_B^E.
* Euler angles are ZYX (yaw, then pitch, then roll), returned and accepted as ``(roll, pitch,
  yaw)`` in radians; ``R = Rz(yaw) Ry(pitch) Rx(roll)`` which is exactly the paper's eq. (1).
* Yaw: in NED/FRD (PX4) yaw 0 = north, positive clockwise seen from above; in ENU/FLU yaw 0 =
  east, positive counter-clockwise. ``yaw_ned = pi/2 - yaw_enu`` (wrapped).

Everything here is plain-float math on sequences (tuples, lists or numpy arrays are accepted);
results are tuples of floats, so the functions are cheap inside a 100-500 Hz control loop.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from offboard.jit import njit

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

_SQRT1_2 = math.sqrt(0.5)

#: Rotation from ENU to NED (and, being an involution, NED to ENU): pi about (1, 1, 0)/sqrt(2).
Q_NED_ENU: Quat = (0.0, _SQRT1_2, _SQRT1_2, 0.0)
#: Rotation from FRD to FLU (and FLU to FRD): pi about body x.
Q_FLU_FRD: Quat = (0.0, 1.0, 0.0, 0.0)

GRAVITY_M_S2 = 9.80665


# ---------------------------------------------------------------------------------------------
# Vectors
# ---------------------------------------------------------------------------------------------


def vec3(v: Sequence[float]) -> Vec3:
    """The first three components of `v` (a list from TOML, a tuple, a numpy row) as floats."""
    return (float(v[0]), float(v[1]), float(v[2]))


def enu_to_ned(v_enu: Sequence[float]) -> Vec3:
    """Vector (position, velocity, acceleration) from ENU to NED."""
    return (float(v_enu[1]), float(v_enu[0]), -float(v_enu[2]))


def ned_to_enu(v_ned: Sequence[float]) -> Vec3:
    """Vector from NED to ENU."""
    return (float(v_ned[1]), float(v_ned[0]), -float(v_ned[2]))


def flu_to_frd(v_flu: Sequence[float]) -> Vec3:
    """Body vector (rates, torques, forces) from FLU to FRD."""
    return (float(v_flu[0]), -float(v_flu[1]), -float(v_flu[2]))


def frd_to_flu(v_frd: Sequence[float]) -> Vec3:
    """Body vector from FRD to FLU."""
    return (float(v_frd[0]), -float(v_frd[1]), -float(v_frd[2]))


# ---------------------------------------------------------------------------------------------
# Quaternions [w, x, y, z]
# ---------------------------------------------------------------------------------------------


def quat_multiply(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product a * b (apply b first, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conjugate(q: Sequence[float]) -> Quat:
    """Inverse of a unit quaternion."""
    return (float(q[0]), -float(q[1]), -float(q[2]), -float(q[3]))


def quat_norm(q: Sequence[float]) -> float:
    return math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])


def quat_normalize(q: Sequence[float]) -> Quat:
    """Unit quaternion with non-negative w (the canonical one of the pair q, -q).

    Raises ValueError for a zero or non-finite quaternion: callers at the link edge decide what
    a bad quaternion means (PX4 ignores such setpoints)."""
    n = quat_norm(q)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {tuple(q)} cannot be normalised")
    s = 1.0 / n if q[0] >= 0.0 else -1.0 / n
    return (q[0] * s, q[1] * s, q[2] * s, q[3] * s)


def quat_rotate(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """Rotate vector v by unit quaternion q (v expressed in q's source frame)."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 * cross(q_vec, v); v' = v + w t + cross(q_vec, t)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def quat_to_rotmat(q: Sequence[float]) -> Mat3:
    """Rotation matrix R with v_a = R v_b for q = q_a_b (unit quaternion)."""
    w, x, y, z = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (
        (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)),
        (2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)),
        (2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)),
    )


def rotmat_to_quat(r: Sequence[Sequence[float]]) -> Quat:
    """Unit quaternion (w >= 0) of a rotation matrix (Shepperd's method, robust everywhere)."""
    m00, m01, m02 = r[0][0], r[0][1], r[0][2]
    m10, m11, m12 = r[1][0], r[1][1], r[1][2]
    m20, m21, m22 = r[2][0], r[2][1], r[2][2]
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 0.0))
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 0.0))
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    return quat_normalize(q)


def euler_zyx_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """Quaternion of R = Rz(yaw) Ry(pitch) Rx(roll) (the paper's eq. 1)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    q = (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def quat_to_euler_zyx(q: Sequence[float]) -> Vec3:
    """(roll, pitch, yaw) in radians of a unit quaternion; yaw and roll in (-pi, pi],
    pitch in [-pi/2, pi/2] (clamped at the gimbal-lock singularity)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def rotmat_to_euler_zyx(r: Sequence[Sequence[float]]) -> Vec3:
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    s = -r[2][0]
    pitch = math.asin(1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
    return (math.atan2(r[2][1], r[2][2]), pitch, math.atan2(r[1][0], r[0][0]))


def euler_zyx_to_rotmat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Mat3:
    """The paper's eq. (1)."""
    cf, sf = math.cos(roll_rad), math.sin(roll_rad)
    ct, st = math.cos(pitch_rad), math.sin(pitch_rad)
    cs, ss = math.cos(yaw_rad), math.sin(yaw_rad)
    return (
        (cs * ct, st * sf * cs - ss * cf, cf * cs * st + sf * ss),
        (ct * ss, sf * ss * st + cf * cs, cf * ss * st - sf * cs),
        (-st, sf * ct, cf * ct),
    )


# ---------------------------------------------------------------------------------------------
# Attitude between ENU/FLU (control) and NED/FRD (PX4)
# ---------------------------------------------------------------------------------------------


def q_ned_frd_from_q_enu_flu(q_enu_flu: Sequence[float]) -> Quat:
    """PX4 attitude (body FRD -> local NED) from the control attitude (body FLU -> ENU)."""
    return quat_normalize(quat_multiply(quat_multiply(Q_NED_ENU, q_enu_flu), Q_FLU_FRD))


def q_enu_flu_from_q_ned_frd(q_ned_frd: Sequence[float]) -> Quat:
    """Control attitude (body FLU -> ENU) from PX4's attitude (body FRD -> local NED)."""
    return quat_normalize(quat_multiply(quat_multiply(Q_NED_ENU, q_ned_frd), Q_FLU_FRD))


# ---------------------------------------------------------------------------------------------
# Angles
# ---------------------------------------------------------------------------------------------


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def yaw_ned_from_enu(yaw_enu_rad: float) -> float:
    """PX4 heading (0 = north, clockwise) from ENU yaw (0 = east, counter-clockwise)."""
    return wrap_pi(0.5 * math.pi - yaw_enu_rad)


def yaw_enu_from_ned(yaw_ned_rad: float) -> float:
    """ENU yaw (0 = east, counter-clockwise) from PX4 heading (0 = north, clockwise)."""
    return wrap_pi(0.5 * math.pi - yaw_ned_rad)


def deg_to_rad(deg: float) -> float:
    return deg * (math.pi / 180.0)


def rad_to_deg(rad: float) -> float:
    return rad * (180.0 / math.pi)


@njit
def rotmat_elements_to_quat(
    m00: float, m01: float, m02: float, m10: float, m11: float, m12: float, m20: float, m21: float, m22: float
) -> Quat:
    """`rotmat_to_quat` of R = [[m00, m01, m02], [m10, m11, m12], [m20, m21, m22]] given as nine
    floats (the control loop's form: no nested tuples). Same result: Shepperd's method, unit
    quaternion with w >= 0; ValueError for a non-finite or zero result. Compiled
    (`offboard.jit`): the outer law's attitude setpoint calls it at every step."""
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 0.0))
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 0.0))
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError("the rotation matrix gives no unit quaternion (zero or not finite)")
    k = 1.0 / n if w >= 0.0 else -1.0 / n
    return (w * k, x * k, y * k, z * k)


# ---- geodetic <-> local (PX4's lib/geo MapProjection) ---------------------------------------

#: PX4's CONSTANTS_RADIUS_OF_EARTH (m).
EARTH_RADIUS_M = 6371000.0


def project_ne(lat_deg: float, lon_deg: float, ref_lat_deg: float, ref_lon_deg: float) -> tuple[float, float]:
    """(north_m, east_m) of a point relative to the reference: PX4's azimuthal equidistant
    projection on a sphere of radius `EARTH_RADIUS_M` (lib/geo MapProjection::project)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    rlat, rlon = math.radians(ref_lat_deg), math.radians(ref_lon_deg)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    sin_r, cos_r = math.sin(rlat), math.cos(rlat)
    cos_dlon = math.cos(lon - rlon)
    arg = max(-1.0, min(1.0, sin_r * sin_lat + cos_r * cos_lat * cos_dlon))
    c = math.acos(arg)
    k = c / math.sin(c) if c > 0.0 else 1.0
    north = k * (cos_r * sin_lat - sin_r * cos_lat * cos_dlon) * EARTH_RADIUS_M
    east = k * cos_lat * math.sin(lon - rlon) * EARTH_RADIUS_M
    return north, east


def unproject_ne(
    north_m: float, east_m: float, ref_lat_deg: float, ref_lon_deg: float
) -> tuple[float, float]:
    """(lat_deg, lon_deg) of a local point: the inverse of `project_ne` (PX4's
    MapProjection::reproject)."""
    x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
    rlat, rlon = math.radians(ref_lat_deg), math.radians(ref_lon_deg)
    c = math.hypot(x, y)
    if c == 0.0:
        return ref_lat_deg, ref_lon_deg
    sin_c, cos_c = math.sin(c), math.cos(c)
    lat = math.asin(cos_c * math.sin(rlat) + x * sin_c * math.cos(rlat) / c)
    lon = rlon + math.atan2(y * sin_c, c * math.cos(rlat) * cos_c - x * math.sin(rlat) * sin_c)
    return math.degrees(lat), math.degrees(lon)
