"""The URDF PyBullet loads: example-robot-data's Baxter with a marker fixed to the gripper.

The pen is a link of the robot (a fixed joint to ``<side>_gripper``), so it is as rigid as
the arm; its barrel's collision ends ``TIP_CLEARANCE`` behind the tip, where a sphere of the
pen's radius is the only part that touches. Only the drawing arm moves: every other joint
(the other arm, the head, the fingers) is welded at its zero posture (type fixed), which is
what their servos held anyway, so PyBullet can merge the fixed links into their parents.
"""
from __future__ import annotations

import re
from pathlib import Path

from ergoframe.errors import PluginError

from ..baxter.kinematics import JOINTS, urdf_path

__all__ = ["prepared_urdf", "check_meshes", "PEN_LINK", "PEN_BODY_RADIUS", "TIP_CLEARANCE"]

PEN_LINK = "pen"
PEN_BODY_RADIUS = 0.009  # a whiteboard marker's barrel, m
TIP_CLEARANCE = 0.015  # the barrel's collision ends this far behind the tip: only the tip touches


def check_meshes(urdf: Path, share: Path) -> list[Path]:
    """Every mesh the URDF names, resolved; PluginError naming the first missing one."""
    text = urdf.read_text()
    paths = []
    for uri in sorted(set(re.findall(r'filename="([^"]+)"', text))):
        p = share / uri[len("package://"):] if uri.startswith("package://") else (urdf.parent / uri)
        if not p.is_file():
            raise PluginError(f"the Baxter URDF {urdf} names the mesh {p}, which does not exist: reinstall "
                              "example-robot-data (pip install --force-reinstall example-robot-data)")
        paths.append(p)
    return paths


def prepared_urdf(side: str, pen_length: float, pen_radius: float, urdf_file: Path | None = None,
                  share: Path | None = None) -> str:
    """The URDF text with absolute mesh paths, a pen link fixed to ``<side>_gripper`` and every
    joint but the drawing arm's seven welded (type fixed)."""
    if urdf_file is None:
        urdf_file, share = urdf_path()
    if not urdf_file.is_file():
        raise PluginError(f"no Baxter URDF at {urdf_file}: install example-robot-data (pip install example-robot-data)")
    share = share if share is not None else urdf_file.parent
    check_meshes(urdf_file, share)
    text = urdf_file.read_text().replace('filename="package://', f'filename="{share.as_posix()}/')
    text = _weld_all_but(text, {f"{side}_{j}" for j in JOINTS})
    L, r = pen_length, pen_radius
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
  <joint name="{side}_pen_fixed" type="fixed">
    <parent link="{side}_gripper"/><child link="{PEN_LINK}"/><origin xyz="0 0 0" rpy="0 0 0"/>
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
