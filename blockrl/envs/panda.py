"""A Franka Emika Panda arm built from primitive geoms (capsules, cylinders, boxes) with the real kinematic chain.

Why primitives: a mesh Panda (134k triangles) renders about 6x slower on CPU (shared/NOTES.md); primitive geoms
render at primitive speed. Link offsets and joint limits are Franka's published values (link1 z=0.333,
link3 y=-0.316, link4 x=0.0825, link5 (-0.0825, 0.384), link7 x=0.088, flange z=0.107). The gripper is replaced
by a closed pusher: a hand block with a fixed finger block whose tip carries the ``ee`` site.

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
    root = mjcf.RootElement(model=name)
    root.compiler.angle = "radian"  # MJCF defaults to degrees; every angle here is in radians
    root.default.geom.contype = 0
    root.default.geom.conaffinity = 0
    root.default.geom.rgba = ROBOT_RGBA
    root.default.geom.group = 0
    root.default.joint.armature = 0.1
    root.default.joint.damping = 1.0
    root.default.site.group = 5

    def body(parent, bname, pos=(0, 0, 0), quat=(1, 0, 0, 0)):
        return parent.add("body", name=bname, pos=pos, quat=quat, gravcomp=1)

    def capsule(b, fromto, r, rgba=ROBOT_RGBA):
        b.add("geom", type="capsule", fromto=fromto, size=[r], rgba=rgba, density=500)

    def joint_drum(b, r=0.062, half=0.06, axis_quat=(1, 0, 0, 0)):
        b.add("geom", type="cylinder", size=[r, half], quat=axis_quat, rgba=JOINT_RGBA, density=500)

    link0 = body(root.worldbody, "link0")
    link0.add("geom", type="cylinder", size=[0.08, 0.04], pos=[0, 0, 0.04], rgba=JOINT_RGBA)
    capsule(link0, [0, 0, 0.06, 0, 0, 0.2], 0.065)

    link1 = body(link0, "link1", pos=(0, 0, 0.333))
    link1.add("joint", name="joint1", axis=[0, 0, 1], range=JOINT_LIMITS[0])
    capsule(link1, [0, 0, -0.13, 0, 0, 0], 0.065)
    joint_drum(link1, axis_quat=(0.7071068, 0.7071068, 0, 0))

    link2 = body(link1, "link2", quat=(1, -1, 0, 0))
    link2.add("joint", name="joint2", axis=[0, 0, 1], range=JOINT_LIMITS[1])
    capsule(link2, [0, 0, 0, 0, -0.22, 0], 0.062)

    link3 = body(link2, "link3", pos=(0, -0.316, 0), quat=(1, 1, 0, 0))
    link3.add("joint", name="joint3", axis=[0, 0, 1], range=JOINT_LIMITS[2])
    capsule(link3, [0, 0, -0.1, 0, 0, 0], 0.058)
    capsule(link3, [0, 0, 0, 0.0825, 0, 0], 0.055)

    link4 = body(link3, "link4", pos=(0.0825, 0, 0), quat=(1, 1, 0, 0))
    link4.add("joint", name="joint4", axis=[0, 0, 1], range=JOINT_LIMITS[3])
    joint_drum(link4, r=0.058, half=0.055)
    capsule(link4, [0, 0, 0, -0.0825, 0.09, 0], 0.055)
    capsule(link4, [-0.0825, 0.09, 0, -0.0825, 0.3, 0], 0.05)

    link5 = body(link4, "link5", pos=(-0.0825, 0.384, 0), quat=(1, -1, 0, 0))
    link5.add("joint", name="joint5", axis=[0, 0, 1], range=JOINT_LIMITS[4])
    capsule(link5, [0, 0, -0.08, 0, 0, 0], 0.05)

    link6 = body(link5, "link6", quat=(1, 1, 0, 0))
    link6.add("joint", name="joint6", axis=[0, 0, 1], range=JOINT_LIMITS[5])
    joint_drum(link6, r=0.05, half=0.05)
    capsule(link6, [0, 0, 0, 0.088, 0, 0], 0.045)

    link7 = body(link6, "link7", pos=(0.088, 0, 0), quat=(1, 1, 0, 0))
    link7.add("joint", name="joint7", axis=[0, 0, 1], range=JOINT_LIMITS[6])
    link7.add("geom", type="cylinder", size=[0.045, 0.04], pos=[0, 0, 0.06], rgba=JOINT_RGBA, density=500)

    hand = body(link7, "hand", pos=(0, 0, 0.107), quat=(0.9238795, 0, 0, -0.3826834))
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

    for jname, kp in zip(JOINT_NAMES, _KP):
        i = JOINT_NAMES.index(jname)
        root.actuator.add(
            "position", name=f"act_{jname}", joint=f"joint{i + 1}", kp=kp, kv=0.05 * kp,
            ctrlrange=JOINT_LIMITS[i], timeconst=actuator_timeconst,
        )
    return root
