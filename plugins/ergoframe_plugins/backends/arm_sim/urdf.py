"""The URDF PyBullet loads: the profile's robot with a pen fixed to its tip frame.

The pen is a link of the robot (a fixed joint to the tip frame, the flange), so it is as rigid
as the arm; its barrel's collision ends ``TIP_CLEARANCE`` behind the tip, where a sphere of the
pen's radius is the only part that touches. Only the moving joints move: every other joint
(another arm, a head, the fingers) is welded at its zero posture (type fixed), which is what
their servos hold anyway, so PyBullet can merge the fixed links into their parents.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from ergoframe.errors import PluginError

from ..arm.kinematics import Chain, pen_rotation

__all__ = ["prepared_urdf", "check_meshes", "pen_length", "PEN_LINK", "PEN_BODY_RADIUS", "TIP_CLEARANCE"]

PEN_LINK = "pen"
PEN_BODY_RADIUS = 0.009  # a whiteboard marker's barrel, m
TIP_CLEARANCE = 0.015  # the barrel's collision ends this far behind the tip: only the tip touches


def check_meshes(urdf: Path, share: Path) -> list[Path]:
    """Every mesh the URDF names, resolved; PluginError naming the first missing one."""
    text = urdf.read_text()
    paths = []
    # <mesh filename=…> only: a URDF's Gazebo section names plugin libraries the same way.
    for uri in sorted(set(re.findall(r'<mesh\b[^>]*\bfilename="([^"]+)"', text))):
        p = share / uri[len("package://"):] if uri.startswith("package://") else (urdf.parent / uri)
        if not p.is_file():
            raise PluginError(f"the URDF {urdf} names the mesh {p}, which does not exist: reinstall "
                              "example-robot-data (pip install --force-reinstall example-robot-data)")
        paths.append(p)
    return paths


def pen_length(offset, axis) -> float:
    """The pen's length from where it is held to its tip: the offset's share along the axis
    (at least 5 cm, so a pen mounted beside the flange still has a barrel)."""
    return max(float(np.dot(offset, axis)), 0.05)


def _rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def prepared_urdf(ch: Chain, offset, axis, pen_radius: float) -> str:
    """The URDF text with absolute mesh paths, a pen link fixed to the tip frame (its tip at
    ``offset``, along ``axis``, both in the tip frame) and every joint but the moving ones
    welded (type fixed)."""
    urdf_file, share = ch.urdf, ch.share
    if not urdf_file.is_file():
        raise PluginError(f"no URDF at {urdf_file}: install example-robot-data (pip install example-robot-data)")
    check_meshes(urdf_file, share)
    text = urdf_file.read_text().replace('filename="package://', f'filename="{share.as_posix()}/')
    # Relative mesh paths are relative to the URDF, not to the temporary copy PyBullet loads.
    text = re.sub(r'(<mesh\b[^>]*\bfilename=")(?![/])([^"]+)"',
                  lambda m: f'{m.group(1)}{(urdf_file.parent / m.group(2)).as_posix()}"', text)
    text = _weld_all_but(text, set(ch.joints))
    L, r = pen_length(offset, axis), pen_radius
    R = pen_rotation(axis)
    origin = np.asarray(offset, float) - L * R[:, 2]  # the pen's back end, in the tip frame
    xyz = " ".join(f"{v:.6f}" for v in origin)
    rpy = " ".join(f"{v:.9f}" for v in _rpy(R))
    barrel = L - TIP_CLEARANCE
    pen = f"""
  <link name="{PEN_LINK}">
    <inertial><origin xyz="0 0 {L / 2:.6f}"/><mass value="0.02"/>
      <inertia ixx="2e-5" ixy="0" ixz="0" iyy="2e-5" iyz="0" izz="1e-6"/></inertial>
    <visual><origin xyz="0 0 {barrel / 2:.6f}"/><geometry><cylinder radius="{PEN_BODY_RADIUS}" length="{barrel:.6f}"/></geometry>
      <material name="pen_barrel"><color rgba="0.92 0.92 0.95 1"/></material></visual>
    <visual><origin xyz="0 0 {barrel + TIP_CLEARANCE / 2:.6f}"/>
      <geometry><cylinder radius="{max(r, 0.002):.6f}" length="{TIP_CLEARANCE:.6f}"/></geometry>
      <material name="pen_tip"><color rgba="0.05 0.1 0.45 1"/></material></visual>
    <collision><origin xyz="0 0 {barrel / 2:.6f}"/><geometry><cylinder radius="{PEN_BODY_RADIUS}" length="{barrel:.6f}"/></geometry></collision>
    <collision><origin xyz="0 0 {L - r:.6f}"/><geometry><sphere radius="{r:.6f}"/></geometry></collision>
  </link>
  <joint name="ergoframe_pen_fixed" type="fixed">
    <parent link="{ch.tip_frame}"/><child link="{PEN_LINK}"/><origin xyz="{xyz}" rpy="{rpy}"/>
  </joint>
</robot>"""
    head, sep, _ = text.rpartition("</robot>")
    if not sep:
        raise PluginError(f"{urdf_file} is not a URDF (no </robot>)")
    return head + pen


def _weld_all_but(urdf: str, moving: set[str]) -> str:
    def weld(m: re.Match) -> str:
        tag = m.group(0)
        name = re.search(r'name="([^"]+)"', tag)
        if name and name.group(1) in moving:
            return tag
        return re.sub(r'type="(revolute|prismatic|continuous)"', 'type="fixed"', tag)
    return re.sub(r"<joint\b[^>]*>", weld, urdf)
