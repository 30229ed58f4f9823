"""The robot as a URDF, and its TF frames for a state (``datasets/README.md`` section 8).

Links, base to tip (the link names are the TF frame names):

* ``<base_frame>``, the root;
* ``<joint>_link`` for each revolute joint, on a ``<revolute>`` joint named after it, with the
  description's ``origin`` and ``axis`` (``T = origin . exp(hat(axis) theta)``, as
  :meth:`~iscr_fusion.kinematics.robot.Revolute.local`);
* ``<segment>_disk<k>``, ``k = 0 .. N-1``, for each continuum segment: disks at arc lengths
  ``s_k = k L / (N - 1)``, each on a ``<floating>`` joint ``<segment>_disk<k>_joint`` whose
  URDF origin is the straight segment (disk 0: the segment's ``origin``; disk ``k``: ``s_k -
  s_{k-1}`` along ``z``) and whose transform TF carries: ``T(s_{k-1})^-1 T(s_k)`` (disk 0:
  ``origin . T(0)``), so the disk frames are :meth:`Robot.backbone` at ``s_k``;
* ``tip`` on a fixed joint ``tip_joint`` at the end of the last element.

Geometry (``<visual>`` and ``<collision>``): each disk is a cylinder of thickness
:data:`DISK_THICKNESS` and radius :data:`DISK_MARGIN` times the largest routing radius
``|r(s_k)|`` of the segment's strings and tendons there; a backbone cylinder of radius
:data:`BACKBONE_RADIUS` runs from each disk to the next (straight, along the disk's ``z``);
rigid offsets (the base to the first element, a link to the next element's origin) are
cylinders of the robot's largest disk radius.  Revolute joints get limits ``[-pi, pi]`` (the
description has none; effort and velocity are not modelled and written as 0).

Mass (``<inertial>``, every link, for simulators): a disk link carries the piece of backbone rod
from its disk to the next one (length ``h = s_{k+1} - s_k``; the last disk a piece of
:data:`DISK_THICKNESS`), of mass ``m = rho A h`` from the segment's ``rod: {density, area}``
(:data:`DEFAULT_ROD_DENSITY`, :data:`DEFAULT_ROD_AREA` when the description gives none), as a
solid cylinder of radius ``r = sqrt(A / pi)`` centred on the piece:
``Ixx = Iyy = m (3 r^2 + h^2) / 12``, ``Izz = m r^2 / 2`` [kg m^2].  Rigid links (the base, the
revolute links) weigh :data:`RIGID_LINK_MASS` and the tip :data:`TIP_MASS`, as solid spheres
of their drawn radius (``I = 2 m r^2 / 5``).  The one comment holds no ``": "`` and no ``" #"``,
so that the text survives being parsed as a YAML plain scalar (``rosparam set /robot_description
"$(cat robot.urdf)"``).

Pure kinematics: the bag writer (``/tf`` in estimate bags) and the ROS node both use it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from .._typing import Array
from ..conventions import DISKS_PER_SEGMENT
from ..errors import RobotDescriptionError
from .lie import so3_exp
from .robot import Revolute, Robot
from .segment import Segment

TIP_LINK = "tip"
"""Name of the tip link (and TF frame)."""
DISK_MARGIN = 1.25
"""Disk radius over the largest routing radius at the disk."""
DISK_THICKNESS = 0.002
"""Disk thickness [m] (at most half the disk spacing)."""
BACKBONE_RADIUS = 0.0012
"""Radius of the backbone cylinders between disks [m]."""
DEFAULT_BODY_RADIUS = 0.01
"""Radius of rigid links [m] of a robot without strings or tendons."""
DEFAULT_ROD_DENSITY = 7850.0
"""Backbone rod density [kg/m^3] when a segment gives no ``rod`` (steel)."""
DEFAULT_ROD_AREA = float(np.pi * 0.0015**2)
"""Backbone rod cross-section [m^2] when a segment gives no ``rod`` (a 3 mm round rod)."""
RIGID_LINK_MASS = 0.1
"""Mass [kg] of the base and of each revolute link (the description has none)."""
TIP_MASS = 0.001
"""Mass [kg] of the tip link (a frame, not a body: small but positive, as simulators require)."""
JOINT_LIMIT = float(np.pi)
"""Revolute limits written to the URDF [rad] (``-JOINT_LIMIT .. JOINT_LIMIT``)."""
COLORS = {"base": (0.35, 0.35, 0.38, 1.0), "link": (0.55, 0.57, 0.62, 1.0), "disk": (0.85, 0.55, 0.15, 1.0),
          "backbone": (0.25, 0.25, 0.25, 1.0), "tip": (0.85, 0.15, 0.15, 1.0)}
"""Material colours (RGBA)."""


@dataclass(frozen=True)
class Frame:
    """One URDF link, which is one TF frame.

    Attributes
    ----------
    name : link / TF frame name.  parent : the parent link (None for the root).
    joint : the joint from the parent (None for the root).  kind : ``root``, ``revolute``,
        ``floating`` or ``fixed``.  origin : 4x4 joint origin in the parent frame (for a floating
        joint, its rest pose: the straight segment).  element : the chain element it belongs to.
    index : the disk index ``k`` (disks only).  s : the disk's arc length [m] (disks only).
    """

    name: str
    parent: str | None
    joint: str | None
    kind: str
    origin: Array
    element: str | None = None
    index: int = 0
    s: float = 0.0


class FrameTree:
    """The URDF's links of a :class:`Robot` with ``disks`` disks per segment, and their transforms.

    Raises
    ------
    RobotDescriptionError
        for fewer than 2 disks, or when two links (or joints) would get the same name.
    """

    def __init__(self, robot: Robot, disks: int = DISKS_PER_SEGMENT) -> None:
        if isinstance(disks, bool) or not isinstance(disks, (int, np.integer)) or disks < 2:
            raise RobotDescriptionError(f"disks per segment must be an integer >= 2, got {disks!r}")
        self.robot = robot
        self.disks = int(disks)
        self.s = {seg.name: np.linspace(0.0, seg.length, self.disks) for seg in robot.segments}
        frames = [Frame(robot.base_frame, None, None, "root", np.eye(4))]
        for e in robot.elements:
            parent = frames[-1].name
            if isinstance(e, Revolute):
                frames.append(Frame(f"{e.name}_link", parent, e.name, "revolute", e.origin, e.name))
                continue
            s = self.s[e.name]
            for k in range(self.disks):
                rest = e.origin if k == 0 else _translation_z(float(s[k] - s[k - 1]))
                frames.append(Frame(f"{e.name}_disk{k}", parent, f"{e.name}_disk{k}_joint", "floating", rest,
                                    e.name, k, float(s[k])))
                parent = frames[-1].name
        frames.append(Frame(TIP_LINK, frames[-1].name, f"{TIP_LINK}_joint", "fixed", np.eye(4)))
        for what, names in (("link", [f.name for f in frames]), ("joint", [f.joint for f in frames[1:]])):
            seen: set[str | None] = set()
            for n in names:
                if n in seen:
                    raise RobotDescriptionError(f"URDF: two {what}s would be named {n!r}; rename a chain element "
                                                f"or the base frame")
                seen.add(n)
        self.frames = frames
        index = {f.name: i for i, f in enumerate(frames)}
        self._parents = np.array([index[str(f.parent)] for f in frames[1:]], dtype=np.intp)
        self._chain = bool(np.array_equal(self._parents, np.arange(len(frames) - 1)))  # parent: the frame before

    @property
    def names(self) -> list[str]:
        """Every link (TF frame) name, base first, in chain order."""
        return [f.name for f in self.frames]

    @property
    def edges(self) -> list[tuple[str, str]]:
        """``(parent, child)`` of every non-root frame, in the order of :meth:`transforms`."""
        return [(f.parent, f.name) for f in self.frames[1:] if f.parent is not None]

    def world(self, q: Array, backbone: Array | None = None) -> Array:
        """Every frame (:attr:`names` order) in the base frame, (K + 1, 4, 4), at robot state ``q``
        (joint angles [rad], coefficients [1/m]); a batch of states (..., n) gives (..., K + 1, 4, 4).

        The disk frames are ``robot.backbone(q, disks)``; pass them as ``backbone`` ((..., D, 4, 4))
        when already computed (an estimate's backbone with ``disks`` points per segment).
        """
        q = np.asarray(q, dtype=float)
        B = self.robot.backbone(q, self.disks) if backbone is None else np.asarray(backbone, dtype=float)
        if B.ndim < 3 or B.shape[-3] != self.disks * len(self.robot.segments):
            raise ValueError(f"backbone has {B.shape[-3] if B.ndim >= 3 else 0} frames, expected {self.disks} "
                             "per segment")
        W = [np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4))]
        b = 0
        for e in self.robot.elements:
            if isinstance(e, Revolute):
                W.append(W[-1] @ e.local(q[..., self.robot.slices[e.name].start]))
            else:
                W.extend(B[..., b + k, :, :] for k in range(self.disks))
                b += self.disks
        W.append(W[-1])  # the tip: the end of the last element
        return np.stack(W, axis=-3)

    def transforms(self, q: Array, backbone: Array | None = None) -> Array:
        """Parent-to-child transforms (K, 4, 4) of every non-root frame, in :attr:`edges` order:
        ``W_parent^-1 W_child`` of :meth:`world` (``q``, ``backbone`` and batches as there:
        (..., K, 4, 4))."""
        W = self.world(q, backbone)
        parents = W[..., :-1, :, :] if self._chain else W[..., self._parents, :, :]
        return _relative(parents, W[..., 1:, :, :])

    def disk_radius(self, seg: Segment, s: float) -> float:
        """:data:`DISK_MARGIN` times the largest routing radius of ``seg``'s paths at ``s`` [m]."""
        radii = [float(np.linalg.norm(p.routing.offsets(np.array([s]))[0][0]))
                 for ps in (seg.strings, seg.tendons) for p in ps.paths]
        return DISK_MARGIN * max(radii) if radii else DEFAULT_BODY_RADIUS


def _relative(A: Array, B: Array) -> Array:
    """``A_i^-1 B_i = [R_A^T R_B, R_A^T (p_B - p_A)]`` for stacks of rigid transforms (..., 4, 4)
    (``R_A^T d`` summed term by term: the rounding of a row-by-vector product)."""
    Rt = np.swapaxes(A[..., :3, :3], -1, -2)
    d = B[..., :3, 3] - A[..., :3, 3]
    out = np.zeros(np.broadcast_shapes(A.shape, B.shape))
    out[..., :3, :3] = Rt @ B[..., :3, :3]
    out[..., :3, 3] = Rt[..., 0] * d[..., 0, None] + Rt[..., 1] * d[..., 1, None] + Rt[..., 2] * d[..., 2, None]
    out[..., 3, 3] = 1.0
    return out


def _translation_z(h: float) -> Array:
    T = np.eye(4)
    T[2, 3] = h
    return T


def rpy_from_rotation(R: Array) -> Array:
    """URDF ``[roll, pitch, yaw]`` of a rotation matrix, ``R = Rz(yaw) Ry(pitch) Rx(roll)``
    (the inverse of :func:`~iscr_fusion.kinematics.lie.pose_from_xyzrpy`; at ``|pitch| = pi/2``
    roll is set to 0)."""
    R = np.asarray(R, dtype=float)
    sp = -float(np.clip(R[2, 0], -1.0, 1.0))
    pitch = float(np.arcsin(sp))
    if abs(sp) > 1.0 - 1e-12:
        return np.array([0.0, pitch, float(np.arctan2(-R[0, 1], R[1, 1]))])
    return np.array([float(np.arctan2(R[2, 1], R[2, 2])), pitch, float(np.arctan2(R[1, 0], R[0, 0]))])


def _num(v: float) -> str:
    v = float(v)
    return repr(0.0 if v == 0.0 else v)


def _vec(v: Array) -> str:
    return " ".join(_num(x) for x in v)


def _origin(parent: ET.Element, T: Array) -> None:
    ET.SubElement(parent, "origin", xyz=_vec(T[:3, 3]), rpy=_vec(rpy_from_rotation(T[:3, :3])))


def _cylinder_along(p: Array) -> Array:
    """The origin of a URDF cylinder (local ``z``) from 0 to ``p``: centre ``p / 2``, ``z`` turned onto
    ``p`` by the smallest rotation."""
    p = np.asarray(p, dtype=float)
    z = p / float(np.linalg.norm(p))
    T = np.eye(4)
    axis = np.array([-z[1], z[0], 0.0])  # e3 x z
    sin = float(np.linalg.norm(axis))
    if sin > 1e-12:
        T[:3, :3] = so3_exp(axis / sin * float(np.arctan2(sin, z[2])))
    elif z[2] < 0:
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = 0.5 * p
    return T


def _shape(link: ET.Element, T: Array, geometry: tuple[str, dict[str, str]], material: str,
           collision: bool = True) -> None:
    for tag in ("visual", "collision") if collision else ("visual",):
        el = ET.SubElement(link, tag)
        _origin(el, T)
        g = ET.SubElement(el, "geometry")
        ET.SubElement(g, geometry[0], attrib=geometry[1])
        if tag == "visual":
            ET.SubElement(el, "material", name=material)


def _cylinder(radius: float, length: float) -> tuple[str, dict[str, str]]:
    return "cylinder", {"radius": _num(radius), "length": _num(length)}


def _yaml_safe(text: str) -> str:
    """``text`` without what ends a YAML plain scalar (``": "``, ``" #"``) or an XML comment (``--``)."""
    while ": " in text or " #" in text or "--" in text:
        text = text.replace(": ", " - ").replace(" #", " no. ").replace("--", "-")
    return text


def rod_of(seg: Segment) -> tuple[float, float]:
    """The segment's rod density [kg/m^3] and cross-section [m^2] (the defaults when not given)."""
    return (float(seg.rod.get("density", DEFAULT_ROD_DENSITY)), float(seg.rod.get("area", DEFAULT_ROD_AREA)))


def _mass_of(tree: FrameTree, f: Frame, body: float) -> tuple[float, Array, Array]:
    """Mass [kg], centre of mass [m] (in the link) and inertia diagonal [kg m^2] of link ``f``
    (the module docstring)."""
    if f.kind == "floating":
        seg = tree.robot.segment(str(f.element))
        rho, area = rod_of(seg)
        s = tree.s[seg.name]
        last = f.index == tree.disks - 1
        h = DISK_THICKNESS if last else float(s[f.index + 1] - s[f.index])
        m = rho * area * h
        r2 = area / np.pi
        com = np.zeros(3) if last else np.array([0.0, 0.0, 0.5 * h])
        return m, com, np.array([m * (3 * r2 + h * h) / 12, m * (3 * r2 + h * h) / 12, m * r2 / 2])
    m, r = (TIP_MASS, 0.4 * body) if f.kind == "fixed" else (RIGID_LINK_MASS, body)
    return m, np.zeros(3), np.full(3, 0.4 * m * r * r)


def _inertial(link: ET.Element, mass: float, com: Array, diag: Array) -> None:
    el = ET.SubElement(link, "inertial")
    ET.SubElement(el, "origin", xyz=_vec(com), rpy="0.0 0.0 0.0")
    ET.SubElement(el, "mass", value=_num(mass))
    ET.SubElement(el, "inertia", ixx=_num(diag[0]), ixy="0.0", ixz="0.0", iyy=_num(diag[1]), iyz="0.0",
                  izz=_num(diag[2]))


def urdf_xml(robot: Robot, disks: int = DISKS_PER_SEGMENT) -> str:
    """The URDF of ``robot`` (see the module docstring) as XML text."""
    tree = FrameTree(robot, disks)
    root = ET.Element("robot", name=robot.name)
    note = (f" generated by iscr-fusion from the robot description {robot.name!r} - "
            f"{len(robot.joints)} revolute joint(s), {len(robot.segments)} segment(s) of "
            f"{tree.disks} disks on floating joints (their transforms come from /tf) ")
    root.append(ET.Comment(_yaml_safe(note)))
    for name, rgba in COLORS.items():
        ET.SubElement(ET.SubElement(root, "material", name=name), "color", rgba=_vec(np.array(rgba)))
    radii = [tree.disk_radius(seg, float(s)) for seg in robot.segments for s in tree.s[seg.name]]
    body = max(radii) if radii else DEFAULT_BODY_RADIUS
    # the rigid offset from each link to the next element's origin (expressed in that link)
    offsets: dict[str, Array] = {}
    for f in tree.frames[1:]:
        if f.parent is not None and (f.kind == "revolute" or (f.kind == "floating" and f.index == 0)):
            offsets[f.parent] = f.origin[:3, 3]
    for f in tree.frames:
        link = ET.SubElement(root, "link", name=f.name)
        p = offsets.get(f.name)
        if p is not None and np.linalg.norm(p) > 1e-9:
            _shape(link, _cylinder_along(p), _cylinder(0.6 * body, float(np.linalg.norm(p))),
                   "base" if f.kind == "root" else "link")
        if f.kind == "revolute":
            e = robot.element(str(f.element))
            assert isinstance(e, Revolute)
            _shape(link, _cylinder_along(e.axis * body) @ _translation_z(-0.5 * body), _cylinder(0.8 * body, 2 * body),
                   "link")
        elif f.kind == "floating":
            seg = robot.segment(str(f.element))
            s = tree.s[seg.name]
            spacing = float(s[1] - s[0])
            _shape(link, np.eye(4), _cylinder(tree.disk_radius(seg, f.s), min(DISK_THICKNESS, 0.5 * spacing)), "disk")
            if f.index < tree.disks - 1:
                _shape(link, _translation_z(0.5 * spacing), _cylinder(BACKBONE_RADIUS, spacing), "backbone")
        elif f.kind == "fixed":
            _shape(link, np.eye(4), ("sphere", {"radius": _num(0.4 * body)}), "tip", collision=False)
        _inertial(link, *_mass_of(tree, f, body))
    for f in tree.frames[1:]:
        j = ET.SubElement(root, "joint", name=str(f.joint), type=f.kind)
        ET.SubElement(j, "parent", link=str(f.parent))
        ET.SubElement(j, "child", link=f.name)
        _origin(j, f.origin)
        if f.kind == "revolute":
            e = robot.element(str(f.element))
            assert isinstance(e, Revolute)
            ET.SubElement(j, "axis", xyz=_vec(e.axis))
            ET.SubElement(j, "limit", lower=_num(-JOINT_LIMIT), upper=_num(JOINT_LIMIT), effort="0", velocity="0")
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
