"""A Franka Emika Panda arm built from primitive geoms (capsules, cylinders, boxes) with the real kinematic chain.

Why primitives: with a mesh Panda (134k triangles) a 3-camera env step ran about 25 steps/s on CPU against
about 147 with primitive geoms, which render at primitive speed. Link offsets and joint limits are Franka's
published values (link1 z=0.333, link3 y=-0.316, link4 x=0.0825, link5 (-0.0825, 0.384), link7 x=0.088, flange
z=0.107). The gripper is replaced by a closed pusher: a hand block with a fixed finger block whose tip carries
the ``ee`` site.

Only the hand and pusher collide (with the table and the objects); the arm links are visual, which keeps contact
handling cheap and matches a push task in which the wrist stays above the objects.
"""
from __future__ import annotations

import numpy as np
from dm_control import mjcf

JOINT_NAMES: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 8))
JOINT_LIMITS = np.array(
    [
        [-2.8973, 2.8973],
        [-1.7628, 1.7628],
        [-2.8973, 2.8973],
        [-3.0718, -0.0698],
        [-2.8973, 2.8973],
        [-0.0175, 3.7525],
        [-2.8973, 2.8973],
    ]
)
# Franka's "ready" posture: the hand points down in front of the base.
HOME_QPOS = np.array([0.0, 0.0, 0.0, -1.5708, 0.0, 1.5708, -0.7854])
# Folded up and turned away: used when the robot must not occlude the table (goal images).
PARK_QPOS = np.array([0.0, -1.3, 0.0, -2.9, 0.0, 2.4, -0.7854])
# Distance from the hand frame to the pusher tip (the ee site).
PUSHER_TIP = 0.105
ROBOT_RGBA = (0.92, 0.92, 0.94, 1.0)
JOINT_RGBA = (0.25, 0.25, 0.28, 1.0)

_KP = (1500.0, 1500.0, 1200.0, 1200.0, 600.0, 600.0, 400.0)


def build_panda(name: str = "panda", actuator_timeconst: float = 0.05) -> mjcf.RootElement:
    """The arm as its own MJCF model: attach it to a scene with ``scene.attach(panda)`` at the base pose.

    Joints ``joint1..7`` get position actuators (``actuator_timeconst`` low-passes the commanded targets so that a
    new set-point per control period moves the arm smoothly instead of jerking it). Gravity is compensated per body.
    """
    root = _root(name)
    link7 = _add_links(root)
    _add_hand(link7)
    _add_actuators(root, actuator_timeconst)
    return root


def _root(name: str) -> mjcf.RootElement:
    """An empty model with the arm's defaults: visual-only geoms, radians, joint armature and damping."""
    root = mjcf.RootElement(model=name)
    root.compiler.angle = "radian"  # MJCF defaults to degrees; every angle here is in radians
    root.default.geom.contype = 0
    root.default.geom.conaffinity = 0
    root.default.geom.rgba = ROBOT_RGBA
    root.default.geom.group = 0
    root.default.joint.armature = 0.1
    root.default.joint.damping = 1.0
    root.default.site.group = 5
    return root


def _body(parent, bname, pos=(0, 0, 0), quat=(1, 0, 0, 0)):
    return parent.add("body", name=bname, pos=pos, quat=quat, gravcomp=1)


def _capsule(b, fromto, r, rgba=ROBOT_RGBA):
    b.add("geom", type="capsule", fromto=fromto, size=[r], rgba=rgba, density=500)


def _joint_drum(b, r=0.062, half=0.06, axis_quat=(1, 0, 0, 0)):
    b.add("geom", type="cylinder", size=[r, half], quat=axis_quat, rgba=JOINT_RGBA, density=500)


def _add_links(root: mjcf.RootElement):
    """The base and links 1-7 with their joints (Franka's offsets and limits); returns link7."""
    link0 = _body(root.worldbody, "link0")
    link0.add("geom", type="cylinder", size=[0.08, 0.04], pos=[0, 0, 0.04], rgba=JOINT_RGBA)
    _capsule(link0, [0, 0, 0.06, 0, 0, 0.2], 0.065)

    link1 = _body(link0, "link1", pos=(0, 0, 0.333))
    link1.add("joint", name="joint1", axis=[0, 0, 1], range=JOINT_LIMITS[0])
    _capsule(link1, [0, 0, -0.13, 0, 0, 0], 0.065)
    _joint_drum(link1, axis_quat=(0.7071068, 0.7071068, 0, 0))

    link2 = _body(link1, "link2", quat=(1, -1, 0, 0))
    link2.add("joint", name="joint2", axis=[0, 0, 1], range=JOINT_LIMITS[1])
    _capsule(link2, [0, 0, 0, 0, -0.22, 0], 0.062)

    link3 = _body(link2, "link3", pos=(0, -0.316, 0), quat=(1, 1, 0, 0))
    link3.add("joint", name="joint3", axis=[0, 0, 1], range=JOINT_LIMITS[2])
    _capsule(link3, [0, 0, -0.1, 0, 0, 0], 0.058)
    _capsule(link3, [0, 0, 0, 0.0825, 0, 0], 0.055)

    link4 = _body(link3, "link4", pos=(0.0825, 0, 0), quat=(1, 1, 0, 0))
    link4.add("joint", name="joint4", axis=[0, 0, 1], range=JOINT_LIMITS[3])
    _joint_drum(link4, r=0.058, half=0.055)
    _capsule(link4, [0, 0, 0, -0.0825, 0.09, 0], 0.055)
    _capsule(link4, [-0.0825, 0.09, 0, -0.0825, 0.3, 0], 0.05)

    link5 = _body(link4, "link5", pos=(-0.0825, 0.384, 0), quat=(1, -1, 0, 0))
    link5.add("joint", name="joint5", axis=[0, 0, 1], range=JOINT_LIMITS[4])
    _capsule(link5, [0, 0, -0.08, 0, 0, 0], 0.05)

    link6 = _body(link5, "link6", quat=(1, 1, 0, 0))
    link6.add("joint", name="joint6", axis=[0, 0, 1], range=JOINT_LIMITS[5])
    _joint_drum(link6, r=0.05, half=0.05)
    _capsule(link6, [0, 0, 0, 0.088, 0, 0], 0.045)

    link7 = _body(link6, "link7", pos=(0.088, 0, 0), quat=(1, 1, 0, 0))
    link7.add("joint", name="joint7", axis=[0, 0, 1], range=JOINT_LIMITS[6])
    link7.add("geom", type="cylinder", size=[0.045, 0.04], pos=[0, 0, 0.06], rgba=JOINT_RGBA, density=500)
    return link7


def _add_hand(link7) -> None:
    """The hand with the closed pusher (the only colliding geoms) and the ``ee`` site at the pusher tip."""
    hand = _body(link7, "hand", pos=(0, 0, 0.107), quat=(0.9238795, 0, 0, -0.3826834))
    hand.add(
        "geom", name="hand", type="box", size=[0.025, 0.09, 0.03], pos=[0, 0, 0.03],
        contype=1, conaffinity=1, density=500,
    )
    # closed fingers: one block with a rounded tip
    hand.add(
        "geom", name="pusher", type="box", size=[0.012, 0.02, 0.0215], pos=[0, 0, 0.0815],
        contype=1, conaffinity=1, rgba=JOINT_RGBA, density=500, friction=[0.6, 0.005, 0.0001],
    )
    hand.add("site", name="ee", pos=[0, 0, PUSHER_TIP], size=[0.005])


def _add_actuators(root: mjcf.RootElement, timeconst: float) -> None:
    """One position servo per joint (gains ``_KP``, damping 5 % of them)."""
    for i, (jname, kp) in enumerate(zip(JOINT_NAMES, _KP)):
        root.actuator.add(
            "position", name=f"act_{jname}", joint=f"joint{i + 1}", kp=kp, kv=0.05 * kp,
            ctrlrange=JOINT_LIMITS[i], timeconst=timeconst,
        )
