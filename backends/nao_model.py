"""The Nao H25 torso and left arm: one source of numbers, three renderings.

``assets/nao_h25_arm.yaml`` holds the reference numbers (joint origins, axes,
limits, velocity and effort limits, masses, centres of mass, inertias about
the centre of mass, primitive geometry).  This module reads it once and
renders it as

* an MJCF model (:func:`mjcf`), for the MuJoCo backend,
* a URDF model (:func:`urdf`), for the PyBullet backend,
* plain numpy forward kinematics (:meth:`ArmModel.forward`), which the
  inverse kinematics of both backends uses and the tests compare with both
  simulators.

The generated files ``assets/nao_h25_left_arm.xml`` and
``assets/nao_h25_left_arm.urdf`` are committed; ``tests/test_nao_model.py``
checks that they equal the generator's output.  Regenerate them with
``python -m casml.backends.nao_model``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache, cached_property
from importlib import resources
from pathlib import Path

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ARM_JOINTS",
    "EFFECTOR",
    "MJCF_FILE",
    "URDF_FILE",
    "ArmModel",
    "Joint",
    "Link",
    "arm_link_points",
    "asset_path",
    "load_arm_model",
    "mjcf",
    "urdf",
    "write_assets",
]

REFERENCE_FILE = "nao_h25_arm.yaml"
MJCF_FILE = "nao_h25_left_arm.xml"
URDF_FILE = "nao_h25_left_arm.urdf"

ARM_JOINTS = ("LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll", "LWristYaw")
"""The five actuated joints, root to tip; the order of every joint vector."""

EFFECTOR = "l_gripper"
"""Name of the end-effector frame (an MJCF site, a fixed URDF link)."""

GRAVITY = 9.81
"""Gravitational acceleration in m/s², in both simulators."""

_DUMMY_MASS = 2.0e-6
_DUMMY_INERTIA = 1.0e-12


@dataclass(frozen=True)
class Link:
    """Inertial and geometric data of one rigid link.

    Parameters
    ----------
    name : str
        Link name (as in the Nao URDF).
    mass : float
        Mass in kg.
    com : tuple of 3 float
        Centre of mass in the link frame, in metres.
    inertia : tuple of 6 float
        ``(ixx, ixy, ixz, iyy, iyz, izz)`` about the centre of mass, axes
        parallel to the link frame, in kg·m².
    geometry : tuple of (str, dict)
        Primitive shapes: ``("box", {"size", "center"})`` or
        ``("capsule", {"from", "to", "radius"})``, in metres.
    """

    name: str
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float, float, float, float]
    geometry: tuple[tuple[str, dict], ...] = ()


@dataclass(frozen=True)
class Joint:
    """One revolute joint of the arm.

    Parameters
    ----------
    name : str
        NAOqi joint name.
    child : Link
        The link the joint moves.
    origin : tuple of 3 float
        Joint origin in the parent link frame, metres (no rotation).
    axis : int
        Index of the rotation axis in the joint frame (0 = x, 1 = y, 2 = z).
    lower, upper : float
        Position limits in radians.
    velocity : float
        Velocity limit in rad/s.
    effort : float
        Torque limit in N·m.
    """

    name: str
    child: Link
    origin: tuple[float, float, float]
    axis: int
    lower: float
    upper: float
    velocity: float
    effort: float


@dataclass(frozen=True)
class ArmModel:
    """The torso and the five-joint left arm, with numpy forward kinematics.

    Parameters
    ----------
    torso : Link
        The base link, fixed in the world; its frame is NAOqi's FRAME_TORSO.
    joints : tuple of Joint
        The arm joints, root to tip, in :data:`ARM_JOINTS` order.
    effector_origin : tuple of 3 float
        The end-effector frame in the last link's frame, metres.
    zero_pose_effector : tuple of 3 float
        The reference end-effector position at zero joints, metres.
    """

    torso: Link
    joints: tuple[Joint, ...]
    effector_origin: tuple[float, float, float]
    zero_pose_effector: tuple[float, float, float]

    @property
    def n_joints(self) -> int:
        """Number of arm joints (5)."""
        return len(self.joints)

    @property
    def lower(self) -> NDArray:
        """Lower joint limits, ndarray of shape (n_joints,), radians."""
        return np.array([j.lower for j in self.joints])

    @property
    def upper(self) -> NDArray:
        """Upper joint limits, ndarray of shape (n_joints,), radians."""
        return np.array([j.upper for j in self.joints])

    @property
    def velocity(self) -> NDArray:
        """Joint velocity limits, ndarray of shape (n_joints,), rad/s."""
        return np.array([j.velocity for j in self.joints])

    @property
    def effort(self) -> NDArray:
        """Joint torque limits, ndarray of shape (n_joints,), N·m."""
        return np.array([j.effort for j in self.joints])

    def forward(self, q: NDArray) -> NDArray:
        """End-effector position in the torso frame.

        Parameters
        ----------
        q : ndarray of shape (n_joints,)
            Joint angles in radians, :data:`ARM_JOINTS` order.

        Returns
        -------
        ndarray of shape (3,)
            Position in metres.
        """
        return self.forward_jacobian(q)[0]

    def forward_jacobian(self, q: NDArray) -> tuple[NDArray, NDArray]:
        """End-effector position and its position Jacobian.

        Parameters
        ----------
        q : ndarray of shape (n_joints,)
            Joint angles in radians.

        Returns
        -------
        position : ndarray of shape (3,)
            End-effector position in the torso frame, metres.
        jacobian : ndarray of shape (3, n_joints)
            ``d position / d q`` in metres per radian.
        """
        position, rows = self.kinematics(np.asarray(q, dtype=np.float64).tolist())
        return np.array(position), np.array(rows)

    def kinematics(self, q: list[float]) -> tuple[list[float], list[list[float]]]:
        """:meth:`forward_jacobian` on plain floats (the IK's inner loop).

        Parameters
        ----------
        q : list of float
            Joint angles in radians.

        Returns
        -------
        position : list of 3 float
            End-effector position, metres.
        rows : list of 3 lists of n_joints float
            The Jacobian's rows, metres per radian.
        """
        # Plain float locals: for a 5-joint chain this is several times faster
        # than 3 x 3 numpy products, and the IK calls it twice per cycle.
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        px = py = pz = 0.0
        frames = []
        for (ox, oy, oz), axis, angle in zip(self._origins, self._axes, q, strict=True):
            px += a00 * ox + a01 * oy + a02 * oz
            py += a10 * ox + a11 * oy + a12 * oz
            pz += a20 * ox + a21 * oy + a22 * oz
            c = math.cos(angle)
            s = math.sin(angle)
            if axis == 0:  # R <- R Rx(angle): columns 1 and 2 turn
                a01, a02 = a01 * c + a02 * s, a02 * c - a01 * s
                a11, a12 = a11 * c + a12 * s, a12 * c - a11 * s
                a21, a22 = a21 * c + a22 * s, a22 * c - a21 * s
                frames.append((a00, a10, a20, px, py, pz))
            elif axis == 1:  # columns 2 and 0 turn
                a02, a00 = a02 * c + a00 * s, a00 * c - a02 * s
                a12, a10 = a12 * c + a10 * s, a10 * c - a12 * s
                a22, a20 = a22 * c + a20 * s, a20 * c - a22 * s
                frames.append((a01, a11, a21, px, py, pz))
            else:  # columns 0 and 1 turn
                a00, a01 = a00 * c + a01 * s, a01 * c - a00 * s
                a10, a11 = a10 * c + a11 * s, a11 * c - a10 * s
                a20, a21 = a20 * c + a21 * s, a21 * c - a20 * s
                frames.append((a02, a12, a22, px, py, pz))
        ox, oy, oz = self.effector_origin
        ex = px + a00 * ox + a01 * oy + a02 * oz
        ey = py + a10 * ox + a11 * oy + a12 * oz
        ez = pz + a20 * ox + a21 * oy + a22 * oz
        rows = [
            [ay * (ez - jz) - az * (ey - jy) for ax, ay, az, jx, jy, jz in frames],
            [az * (ex - jx) - ax * (ez - jz) for ax, ay, az, jx, jy, jz in frames],
            [ax * (ey - jy) - ay * (ex - jx) for ax, ay, az, jx, jy, jz in frames],
        ]
        return [ex, ey, ez], rows

    @cached_property
    def _origins(self) -> tuple[tuple[float, float, float], ...]:
        return tuple(j.origin for j in self.joints)

    @cached_property
    def _axes(self) -> tuple[int, ...]:
        return tuple(j.axis for j in self.joints)


def asset_path(name: str) -> Path:
    """Filesystem path of a file in ``casml/backends/assets``.

    Parameters
    ----------
    name : str
        File name, e.g. :data:`MJCF_FILE`.

    Returns
    -------
    pathlib.Path
    """
    return Path(str(resources.files("casml.backends").joinpath("assets", name)))


def _triple(values: list) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in values)
    return (x, y, z)


def _link(name: str, data: dict) -> Link:
    geometry = []
    for kind in ("box", "capsule"):
        if kind in data:
            geometry.append((kind, dict(data[kind])))
    ixx, ixy, ixz, iyy, iyz, izz = (float(v) for v in data["inertia"])
    return Link(
        name=name,
        mass=float(data["mass"]),
        com=_triple(data["com"]),
        inertia=(ixx, ixy, ixz, iyy, iyz, izz),
        geometry=tuple(geometry),
    )


@cache
def load_arm_model() -> ArmModel:
    """Read ``assets/nao_h25_arm.yaml`` into an :class:`ArmModel` (cached).

    Returns
    -------
    ArmModel
    """
    data = yaml.safe_load(asset_path(REFERENCE_FILE).read_text(encoding="utf-8"))
    joints = []
    for spec in data["joints"]:
        axis = [int(a) for a in spec["axis"]]
        if sorted(axis) != [0, 0, 1]:
            raise ValueError(f"joint {spec['name']}: axis must be a unit x, y or z, got {axis}")
        lower, upper = (float(v) for v in spec["limit"])
        joints.append(
            Joint(
                name=spec["name"],
                child=_link(spec["child"], data["links"][spec["child"]]),
                origin=_triple(spec["origin"]),
                axis=axis.index(1),
                lower=lower,
                upper=upper,
                velocity=float(spec["velocity"]),
                effort=float(spec["effort"]),
            )
        )
    names = tuple(j.name for j in joints)
    if names != ARM_JOINTS:
        raise ValueError(f"{REFERENCE_FILE}: expected joints {ARM_JOINTS}, got {names}")
    return ArmModel(
        torso=_link("torso", data["torso"]),
        joints=tuple(joints),
        effector_origin=_triple(data["end_effector"]["origin"]),
        zero_pose_effector=_triple(data["reference"]["zero_pose_effector"]),
    )


# --------------------------------------------------------------------------- rendering


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.9g}" for v in values)


def _capsule_rpy(start: list, end: list) -> tuple[tuple[float, float, float], float, float]:
    """Midpoint, pitch and yaw that turn a URDF capsule (along z) onto ``start → end``."""
    d = np.subtract(end, start, dtype=float)
    pitch = math.acos(d[2] / float(np.linalg.norm(d)))
    yaw = math.atan2(d[1], d[0])
    mid = _triple(list((np.asarray(start, dtype=float) + np.asarray(end, dtype=float)) / 2))
    return mid, pitch, yaw


def _mjcf_geoms(link: Link, indent: str) -> list[str]:
    lines = []
    for kind, g in link.geometry:
        if kind == "box":
            half = [s / 2 for s in g["size"]]
            lines.append(
                f'{indent}<geom type="box" size="{_fmt(*half)}" pos="{_fmt(*g["center"])}"/>'
            )
        else:
            lines.append(
                f'{indent}<geom type="capsule" fromto="{_fmt(*g["from"], *g["to"])}" '
                f'size="{_fmt(g["radius"])}"/>'
            )
    return lines


def _mjcf_inertial(link: Link, indent: str) -> str:
    ixx, ixy, ixz, iyy, iyz, izz = link.inertia
    return (
        f'{indent}<inertial pos="{_fmt(*link.com)}" mass="{_fmt(link.mass)}" '
        f'fullinertia="{_fmt(ixx, iyy, izz, ixy, ixz, iyz)}"/>'
    )


def mjcf(
    model: ArmModel | None = None, *, timestep: float = 0.002, servo_timeconst: float = 0.003
) -> str:
    """Render the arm as MJCF text.

    The torso is welded to the world (a body without a joint); inertials are
    taken about the centre of mass (``fullinertia`` with ``pos`` = CoM); each
    joint has a position actuator whose force is limited to the joint's
    effort limit and whose target passes through a first-order filter of
    time constant ``servo_timeconst`` (it softens the step in the target at
    the start of each 20 ms cycle).  The gains are placeholders (``kp = 1``)
    that the MuJoCo backend scales to each joint's inertia every cycle.

    Parameters
    ----------
    model : ArmModel or None
        Defaults to :func:`load_arm_model`.
    timestep : float
        Physics timestep in seconds.
    servo_timeconst : float
        Time constant of the servo target filter in seconds.

    Returns
    -------
    str
    """
    model = model or load_arm_model()
    lines = [
        '<mujoco model="nao_h25_left_arm">',
        "  <!-- generated by casml.backends.nao_model from assets/nao_h25_arm.yaml -->",
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_fmt(timestep)}" integrator="implicitfast" '
        f'gravity="0 0 {_fmt(-GRAVITY)}">',
        '    <flag contact="disable"/>',
        "  </option>",
        "  <worldbody>",
        '    <body name="torso">',
        _mjcf_inertial(model.torso, "      "),
        *_mjcf_geoms(model.torso, "      "),
    ]
    indent = "      "
    for joint in model.joints:
        axis = [0, 0, 0]
        axis[joint.axis] = 1
        lines += [
            f'{indent}<body name="{joint.child.name}" pos="{_fmt(*joint.origin)}">',
            f'{indent}  <joint name="{joint.name}" type="hinge" axis="{_fmt(*axis)}" '
            f'range="{_fmt(joint.lower, joint.upper)}"/>',
            _mjcf_inertial(joint.child, indent + "  "),
            *_mjcf_geoms(joint.child, indent + "  "),
        ]
        indent += "  "
    lines.append(f'{indent}<site name="{EFFECTOR}" pos="{_fmt(*model.effector_origin)}"/>')
    for _ in model.joints:
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines += ["    </body>", "  </worldbody>", "  <actuator>"]
    for joint in model.joints:
        lines.append(
            f'    <position name="{joint.name}" joint="{joint.name}" kp="1" '
            f'timeconst="{_fmt(servo_timeconst)}" '
            f'ctrlrange="{_fmt(joint.lower, joint.upper)}" '
            f'forcerange="{_fmt(-joint.effort, joint.effort)}"/>'
        )
    lines += ["  </actuator>", "</mujoco>", ""]
    return "\n".join(lines)


def _urdf_inertial(mass: float, com: tuple, inertia: tuple) -> list[str]:
    ixx, ixy, ixz, iyy, iyz, izz = inertia
    return [
        "    <inertial>",
        f'      <origin xyz="{_fmt(*com)}" rpy="0 0 0"/>',
        f'      <mass value="{_fmt(mass)}"/>',
        f'      <inertia ixx="{_fmt(ixx)}" ixy="{_fmt(ixy)}" ixz="{_fmt(ixz)}" '
        f'iyy="{_fmt(iyy)}" iyz="{_fmt(iyz)}" izz="{_fmt(izz)}"/>',
        "    </inertial>",
    ]


def _urdf_shapes(link: Link) -> list[str]:
    lines = []
    for kind, g in link.geometry:
        if kind == "box":
            origin = f'<origin xyz="{_fmt(*g["center"])}" rpy="0 0 0"/>'
            shape = f'<box size="{_fmt(*g["size"])}"/>'
        else:
            mid, pitch, yaw = _capsule_rpy(g["from"], g["to"])
            length = float(np.linalg.norm(np.subtract(g["to"], g["from"], dtype=float)))
            origin = f'<origin xyz="{_fmt(*mid)}" rpy="{_fmt(0.0, pitch, yaw)}"/>'
            shape = f'<capsule radius="{_fmt(g["radius"])}" length="{_fmt(length)}"/>'
        for tag in ("visual", "collision"):
            lines += [
                f"    <{tag}>",
                f"      {origin}",
                f"      <geometry>{shape}</geometry>",
                f"    </{tag}>",
            ]
    return lines


def _urdf_link(link: Link) -> list[str]:
    return [
        f'  <link name="{link.name}">',
        *_urdf_inertial(link.mass, link.com, link.inertia),
        *_urdf_shapes(link),
        "  </link>",
    ]


def urdf(model: ArmModel | None = None) -> str:
    """Render the arm as URDF text.

    ``<inertia>`` is about the centre of mass (URDF convention), the
    end effector is a fixed link ``l_gripper`` with a negligible diagonal
    inertia at its origin (so PyBullet's link frame and inertial frame
    coincide there), and every joint carries its position, velocity and
    effort limits.

    Parameters
    ----------
    model : ArmModel or None
        Defaults to :func:`load_arm_model`.

    Returns
    -------
    str
    """
    model = model or load_arm_model()
    lines = [
        '<?xml version="1.0"?>',
        "<!-- generated by casml.backends.nao_model from assets/nao_h25_arm.yaml -->",
        '<robot name="nao_h25_left_arm">',
        *_urdf_link(model.torso),
    ]
    parent = model.torso.name
    for joint in model.joints:
        axis = [0, 0, 0]
        axis[joint.axis] = 1
        lines += [
            f'  <joint name="{joint.name}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="{joint.child.name}"/>',
            f'    <origin xyz="{_fmt(*joint.origin)}" rpy="0 0 0"/>',
            f'    <axis xyz="{_fmt(*axis)}"/>',
            f'    <limit lower="{_fmt(joint.lower)}" upper="{_fmt(joint.upper)}" '
            f'effort="{_fmt(joint.effort)}" velocity="{_fmt(joint.velocity)}"/>',
            "  </joint>",
            *_urdf_link(joint.child),
        ]
        parent = joint.child.name
    tiny = (_DUMMY_INERTIA, 0.0, 0.0, _DUMMY_INERTIA, 0.0, _DUMMY_INERTIA)
    lines += [
        '  <joint name="LHand_effector" type="fixed">',
        f'    <parent link="{parent}"/>',
        f'    <child link="{EFFECTOR}"/>',
        f'    <origin xyz="{_fmt(*model.effector_origin)}" rpy="0 0 0"/>',
        "  </joint>",
        f'  <link name="{EFFECTOR}">',
        *_urdf_inertial(_DUMMY_MASS, (0.0, 0.0, 0.0), tiny),
        "  </link>",
        "</robot>",
        "",
    ]
    return "\n".join(lines)


def write_assets(directory: Path | None = None) -> list[Path]:
    """Write the generated MJCF and URDF files.

    Parameters
    ----------
    directory : pathlib.Path or None
        Target folder; defaults to the source tree's ``assets`` folder.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    directory = directory or Path(__file__).resolve().parent / "assets"
    written = []
    for name, text in ((MJCF_FILE, mjcf()), (URDF_FILE, urdf())):
        path = directory / name
        path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


if __name__ == "__main__":
    for path in write_assets():
        print(f"wrote {path}")


def arm_link_points(joint_angles: ArrayLike, model: ArmModel | None = None) -> NDArray:
    """The Nao's left arm as link endpoints, by the arm model's forward kinematics.

    What the Rerun recording draws when the states (or a part of them) are
    the five arm joint angles; the hand positions alone do not fix the arm.

    Parameters
    ----------
    joint_angles : array-like of shape (n_steps + 1, 5)
        LShoulderPitch, LShoulderRoll, LElbowYaw, LElbowRoll, LWristYaw, rad.
    model : ArmModel, optional
        The arm (default: :func:`load_arm_model`, the reference file's).

    Returns
    -------
    ndarray of shape (n_steps + 1, 7, 3)
        Per step, the torso frame's origin, the five joints' origins and the
        end effector, metres in the torso frame: one line strip from the torso
        to the hand (joints that share an origin repeat a point).
    """
    model = load_arm_model() if model is None else model
    q = np.atleast_2d(np.asarray(joint_angles, dtype=float))
    if q.ndim != 2 or q.shape[1] != model.n_joints:
        raise ValueError(
            f"joint_angles must have shape (n_steps + 1, {model.n_joints}), got {q.shape}"
        )
    # The chain of ArmModel.kinematics, for every step at once: each joint's origin is
    # placed by the rotation so far, then the rotation turns about the joint's axis.
    n = len(q)
    rotation = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    out = np.zeros((n, model.n_joints + 2, 3))
    position = np.zeros((n, 3))
    for k, (origin, axis) in enumerate(zip(model._origins, model._axes, strict=True)):
        position = position + rotation @ np.asarray(origin)
        out[:, k + 1] = position
        c, s = np.cos(q[:, k]), np.sin(q[:, k])
        turn = np.zeros((n, 3, 3))
        i, j = ((1, 2), (2, 0), (0, 1))[axis]  # the plane the axis turns, right-handed
        turn[:, axis, axis] = 1.0
        turn[:, i, i] = c
        turn[:, j, j] = c
        turn[:, j, i] = s
        turn[:, i, j] = -s
        rotation = rotation @ turn
    out[:, -1] = position + rotation @ np.asarray(model.effector_origin)
    return out
