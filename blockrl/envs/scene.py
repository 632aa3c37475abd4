"""The tabletop scene: MJCF (via ``dm_control.mjcf``), object slots, robot state and a fast multi-view renderer.

World frame (see :mod:`blockrl.envs.cameras`): z up, metres, the table top is the plane z = 0 and its centre is the
origin. The Panda stands on a pedestal behind the table at ``ROBOT_BASE`` (the -x side), facing +x.

Objects: each of the ``num_objects`` slots is one free body that holds one geom per (shape, size); ``set_objects``
shows the chosen geom (collision on, rendered in group 0), hides the others (no collision, group 3, which is
never rendered) and sets the body's mass and inertia analytically. A slot without a spec is parked below the floor.
Every object's body frame sits at the centre of its bounding box, so a resting object has ``z = half_extent``.

Rendering: one ``mjv_updateScene`` per call, then every view is drawn into its own viewport of one offscreen
buffer and read back with one ``mjr_readPixels`` (and once more for segmentation). Arbitrary poses are rendered
through spare fixed cameras (``view0..``) whose pose and fovy are written into the model before each call; the
image matches ``camera_matrices`` exactly (tested by projecting object centres into the segmentation).
"""
from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np
from dm_control import mjcf

from blockrl.envs import panda as panda_lib
from blockrl.envs.attributes import (AGENT_ID, BACKGROUND_ID, ENV_SHAPES, OBJECT_ID_OFFSET, SHAPES,
                                     SIZE_HALF_EXTENT, SIZES, ObjectSpec)
from blockrl.envs.cameras import CameraPose, intrinsics

TABLE_HALF = (0.25, 0.30)  # x, y half extents: ECRL's 0.5 x 0.6 m table
TABLE_HEIGHT = 0.75
TABLE_RGBA = (0.96, 0.96, 0.96, 1.0)
FLOOR_RGBA = (0.45, 0.45, 0.47, 1.0)
ROBOT_BASE = (-0.54, 0.0, 0.0)
OBJECT_DENSITY = 500.0  # kg/m^3
PARK_Z = -5.0  # unused object slots wait here

BACKGROUND, ROBOT = BACKGROUND_ID, AGENT_ID  # segmentation labels; object i is OBJECT_ID_OFFSET + i
_VISIBLE_GROUP, _HIDDEN_GROUP = 0, 3
_CONE_SEGMENTS = 24


def cone_vertices(segments: int = _CONE_SEGMENTS) -> np.ndarray:
    """A unit cone: base circle of radius 1 at z = -1, apex at z = +1 (scaled per size by the mesh asset)."""
    angles = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles), -np.ones_like(angles)], axis=1)
    return np.concatenate([[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]], axis=0)


def cylinder_vertices(segments: int = _CONE_SEGMENTS) -> np.ndarray:
    """A unit cylinder (radius 1, z in [-1, 1]) as a mesh: smooth even with the coarse primitive tessellation."""
    angles = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return np.concatenate([np.c_[ring, -np.ones(segments)], np.c_[ring, np.ones(segments)]], axis=0)


def object_mass_inertia(shape: str, h: float, density: float = OBJECT_DENSITY):
    """Mass, diagonal inertia and centre-of-mass offset (body frame at the bounding-box centre)."""
    if shape == "cube":
        m = density * (2 * h) ** 3
        i = m * (2 * h) ** 2 / 6.0
        return m, np.array([i, i, i]), np.zeros(3)
    if shape == "cylinder":  # radius h, height 2h
        m = density * np.pi * h**2 * 2 * h
        return m, np.array([m * (3 * h**2 + 4 * h**2) / 12.0] * 2 + [m * h**2 / 2.0]), np.zeros(3)
    if shape == "cone":  # radius h, height 2h, centre of mass a quarter of the height above the base
        H = 2 * h
        m = density * np.pi * h**2 * H / 3.0
        ixx = m * (3 * h**2 / 20.0 + 3 * H**2 / 80.0)
        return m, np.array([ixx, ixx, 3 * m * h**2 / 10.0]), np.array([0.0, 0.0, -h / 2.0])
    if shape == "sphere":
        m = density * 4.0 / 3.0 * np.pi * h**3
        return m, np.array([0.4 * m * h**2] * 3), np.zeros(3)
    raise ValueError(f"unknown shape {shape!r}; allowed values are {list(SHAPES)}")


def _quat_from_cv_extrinsics(extrinsics: np.ndarray) -> np.ndarray:
    """MuJoCo camera quaternion (x right, y up, looking down -z) for an OpenCV camera-to-world pose."""
    rot = np.stack([extrinsics[:3, 0], -extrinsics[:3, 1], -extrinsics[:3, 2]], axis=1)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, rot.reshape(-1))
    return quat


class TabletopScene:
    """Table, optional Panda, ``num_objects`` object slots and a multi-view renderer.

    Args:
        num_objects: object slots (1..4 in practice; ``set_objects`` may fill fewer).
        with_robot: build the Panda (False gives a robot-free tabletop, e.g. for datasets without an agent).
        image_size: default render height = width.
        shapes: the shapes a slot can take (one geom per shape and size is pre-built).
        max_views: spare cameras (views rendered per buffer pass; more views are rendered in several passes).
        timestep: physics step (s).
    """

    def __init__(
        self,
        num_objects: int = 2,
        with_robot: bool = True,
        image_size: int = 64,
        shapes: Sequence[str] = ENV_SHAPES,
        max_views: int = 8,
        timestep: float = 0.005,
        actuator_timeconst: float = 0.05,
    ) -> None:
        if num_objects < 0:
            raise ValueError(f"num_objects must be >= 0, got {num_objects}")
        bad = [s for s in shapes if s not in SHAPES]
        if bad:
            raise ValueError(f"unknown shape {bad}; allowed values are {list(SHAPES)}")
        if image_size < 1:
            raise ValueError(f"image_size must be positive, got {image_size}")
        self.num_objects = int(num_objects)
        self.with_robot = bool(with_robot)
        self.image_size = int(image_size)
        self.shapes = tuple(shapes)
        self.max_views = int(max_views)
        self.model_xml_root = self._build(timestep, actuator_timeconst)
        self.physics = mjcf.Physics.from_mjcf_model(self.model_xml_root)
        self._index()
        self.specs: list[ObjectSpec | None] = [None] * self.num_objects
        self._visibility_version = 0
        for i in range(self.num_objects):
            self._show_slot(i, None)
        if self.with_robot:
            self.set_robot_qpos(panda_lib.HOME_QPOS)
        self.physics.forward()
        self._render_state = None  # GL-side objects, created on the first render only

    # ------------------------------------------------------------------ building
    def _build(self, timestep: float, actuator_timeconst: float) -> mjcf.RootElement:
        root = mjcf.RootElement(model="blockrl_tabletop")
        root.compiler.angle = "radian"
        root.option.timestep = timestep
        root.option.integrator = "implicitfast"
        root.option.cone = "elliptic"
        root.option.noslip_iterations = 0
        root.visual.quality.shadowsize = 0
        # coarse tessellation: triangle count, not resolution, dominates software rendering time; the floor plane
        # is drawn as one quad (its third size is the render grid spacing)
        root.visual.quality.numslices = 8
        root.visual.quality.numstacks = 3
        root.visual.quality.numquads = 1
        root.visual.headlight.ambient = (0.45, 0.45, 0.45)
        root.visual.headlight.diffuse = (0.45, 0.45, 0.45)
        root.visual.headlight.specular = (0.0, 0.0, 0.0)
        root.visual.map.znear = 0.01
        g = getattr(root.visual, "global")
        # exactly one row of views: a larger buffer costs clearing time on every render
        g.offwidth = self.max_views * self.image_size
        g.offheight = self.image_size
        root.statistic.extent = 2.0
        root.statistic.center = (0.0, 0.0, 0.0)
        root.default.geom.friction = (0.5, 0.005, 0.0001)
        root.default.geom.solref = (0.005, 1.0)
        root.default.site.group = 5

        wb = root.worldbody
        wb.add("light", name="top", pos=[0.3, 0.0, 2.0], dir=[-0.15, 0.0, -1.0], directional=True,
               castshadow=False, diffuse=[0.55, 0.55, 0.55], specular=[0.05, 0.05, 0.05])
        wb.add("geom", name="floor", type="plane", size=[3.0, 3.0, 3.0], pos=[0, 0, -TABLE_HEIGHT],
               rgba=FLOOR_RGBA, contype=1, conaffinity=1)
        tx, ty = TABLE_HALF
        wb.add("geom", name="table", type="box", size=[tx, ty, 0.02], pos=[0, 0, -0.02], rgba=TABLE_RGBA,
               contype=1, conaffinity=1)
        leg_h = (TABLE_HEIGHT - 0.04) / 2
        for k, (sx, sy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
            wb.add("geom", name=f"table_leg{k}", type="box", size=[0.02, 0.02, leg_h],
                   pos=[sx * (tx - 0.03), sy * (ty - 0.03), -0.04 - leg_h], rgba=TABLE_RGBA)
        if self.with_robot:
            bx, by, bz = ROBOT_BASE
            wb.add("geom", name="pedestal", type="box", size=[0.12, 0.12, TABLE_HEIGHT / 2],
                   pos=[bx - 0.02, by, bz - TABLE_HEIGHT / 2], rgba=(0.3, 0.3, 0.32, 1.0))
            site = wb.add("site", name="robot_base", pos=ROBOT_BASE)
            site.attach(panda_lib.build_panda(actuator_timeconst=actuator_timeconst))
        for v in range(self.max_views):
            wb.add("camera", name=f"view{v}", pos=[1.0, 0.0, 1.0], quat=[1, 0, 0, 0], mode="fixed", fovy=45.0)

        # cones (no MuJoCo primitive) and object cylinders are meshes; the robot's primitives render coarsely
        for shape, verts in (("cone", cone_vertices()), ("cylinder", cylinder_vertices())):
            if shape in self.shapes:
                for size in SIZES:
                    root.asset.add("mesh", name=f"{shape}_{size}", vertex=verts.reshape(-1),
                                   scale=[SIZE_HALF_EXTENT[size]] * 3)
        for i in range(self.num_objects):
            body = wb.add("body", name=f"obj{i}", pos=[0, 0, PARK_Z - i])
            body.add("freejoint", name=f"obj{i}_joint")
            for shape in self.shapes:
                for size in SIZES:
                    h = SIZE_HALF_EXTENT[size]
                    kw = dict(name=f"obj{i}_{shape}_{size}", rgba=(0.5, 0.5, 0.5, 1.0), contype=0,
                              conaffinity=0, group=_HIDDEN_GROUP, mass=0.01)
                    if shape == "cube":
                        body.add("geom", type="box", size=[h, h, h], **kw)
                    elif shape == "sphere":
                        body.add("geom", type="sphere", size=[h], **kw)
                    else:  # cone, cylinder
                        body.add("geom", type="mesh", mesh=f"{shape}_{size}", **kw)
        return root

    def _index(self) -> None:
        """Ids and addresses used on every step (resolved once)."""
        m = self.physics.model
        self._mj_model = m.ptr
        self._mj_data = self.physics.data.ptr
        self.geom_role = np.zeros(m.ngeom, dtype=np.uint8)
        self._obj_body = np.array([m.name2id(f"obj{i}", "body") for i in range(self.num_objects)], dtype=int)
        self._obj_qadr = np.array(
            [m.jnt_qposadr[m.name2id(f"obj{i}_joint", "joint")] for i in range(self.num_objects)], dtype=int)
        self._obj_vadr = np.array(
            [m.jnt_dofadr[m.name2id(f"obj{i}_joint", "joint")] for i in range(self.num_objects)], dtype=int)
        self._obj_geoms: list[dict[tuple[str, str], int]] = []
        for i in range(self.num_objects):
            geoms = {}
            for shape in self.shapes:
                for size in SIZES:
                    gid = m.name2id(f"obj{i}_{shape}_{size}", "geom")
                    geoms[(shape, size)] = gid
                    self.geom_role[gid] = OBJECT_ID_OFFSET + i
            self._obj_geoms.append(geoms)
        self._view_cam = np.array([m.name2id(f"view{v}", "camera") for v in range(self.max_views)], dtype=int)
        if self.with_robot:
            prefix = "panda/"
            robot_bodies = {b for b in range(m.nbody) if m.id2name(b, "body").startswith(prefix)}
            for gid in range(m.ngeom):
                if m.geom_bodyid[gid] in robot_bodies:
                    self.geom_role[gid] = ROBOT
            jids = [m.name2id(prefix + j, "joint") for j in panda_lib.JOINT_NAMES]
            self._arm_qadr = np.array([m.jnt_qposadr[j] for j in jids], dtype=int)
            self._arm_vadr = np.array([m.jnt_dofadr[j] for j in jids], dtype=int)
            self._arm_act = np.array(
                [m.name2id(f"{prefix}act_{j}", "actuator") for j in panda_lib.JOINT_NAMES], dtype=int)
            self._ee_site = m.name2id(prefix + "ee", "site")
            self._act_adr = np.array([m.actuator_actadr[a] for a in self._arm_act], dtype=int)

    # ------------------------------------------------------------------ objects
    def _show_slot(self, i: int, spec: ObjectSpec | None) -> None:
        m = self.physics.model
        for (shape, size), gid in self._obj_geoms[i].items():
            on = spec is not None and shape == spec.shape and size == spec.size
            m.geom_contype[gid] = m.geom_conaffinity[gid] = int(on)
            m.geom_group[gid] = _VISIBLE_GROUP if on else _HIDDEN_GROUP
            if on:
                m.geom_rgba[gid] = (*spec.rgb, 1.0)
        b = self._obj_body[i]
        if spec is None:
            m.body_mass[b], m.body_inertia[b], m.body_ipos[b] = 0.01, (1e-6, 1e-6, 1e-6), (0, 0, 0)
        else:
            mass, inertia, com = object_mass_inertia(spec.shape, spec.half_extent)
            m.body_mass[b], m.body_inertia[b], m.body_ipos[b] = mass, inertia, com
        m.body_iquat[b] = (1, 0, 0, 0)

    def set_objects(self, specs: Sequence[ObjectSpec]) -> None:
        """Give slot i the shape, size and color of ``specs[i]``; slots beyond ``len(specs)`` are parked."""
        if len(specs) > self.num_objects:
            raise ValueError(f"{len(specs)} object specs for a scene with {self.num_objects} object slots")
        for s in specs:
            if s.shape not in self.shapes:
                raise ValueError(f"unknown shape {s.shape!r} for this scene; allowed values are {list(self.shapes)}")
            if s.size not in SIZES:
                raise ValueError(f"unknown size {s.size!r}; allowed values are {list(SIZES)}")
        self.specs = list(specs) + [None] * (self.num_objects - len(specs))
        self._visibility_version += 1
        for i, spec in enumerate(self.specs):
            self._show_slot(i, spec)
        # masses changed: refresh derived constants (mj_setConst works on a scratch copy of the state)
        scratch = mujoco.MjData(self._mj_model)
        mujoco.mj_setConst(self._mj_model, scratch)
        self.park_unused()

    def reset_state(self) -> None:
        """Fresh simulation state (time, velocities, warm-starts, actuator filters) with the arm at ``HOME_QPOS``.

        Call it before composing a new scene so that nothing depends on the previous one (determinism).
        """
        mujoco.mj_resetData(self._mj_model, self._mj_data)
        self.park_unused()
        if self.with_robot:
            self.set_robot_qpos(panda_lib.HOME_QPOS)
        else:
            self.physics.forward()

    def park_unused(self) -> None:
        d = self.physics.data
        for i, spec in enumerate(self.specs):
            if spec is None:
                q = self._obj_qadr[i]
                d.qpos[q:q + 7] = (0.0, 0.0, PARK_Z - i, 1.0, 0.0, 0.0, 0.0)
                d.qvel[self._obj_vadr[i]:self._obj_vadr[i] + 6] = 0.0

    @property
    def active_objects(self) -> int:
        return sum(s is not None for s in self.specs)

    def object_half_extents(self) -> np.ndarray:
        return np.array([s.half_extent if s is not None else 0.0 for s in self.specs])

    def set_object_poses(self, positions, yaw=None) -> None:
        """Place the active objects upright. ``positions`` is ``[k,2]`` (xy; resting on the table) or ``[k,3]``."""
        pos = np.asarray(positions, dtype=np.float64)
        k = self.active_objects
        if pos.ndim != 2 or pos.shape[0] != k or pos.shape[1] not in (2, 3):
            raise ValueError(f"object positions must be [{k},2] or [{k},3], got shape {tuple(pos.shape)}")
        yaw = np.zeros(k) if yaw is None else np.asarray(yaw, dtype=np.float64).reshape(k)
        d = self.physics.data
        half = self.object_half_extents()
        for i in range(k):
            q = self._obj_qadr[i]
            z = pos[i, 2] if pos.shape[1] == 3 else half[i]
            d.qpos[q:q + 3] = (pos[i, 0], pos[i, 1], z)
            d.qpos[q + 3:q + 7] = (np.cos(yaw[i] / 2), 0.0, 0.0, np.sin(yaw[i] / 2))
            d.qvel[self._obj_vadr[i]:self._obj_vadr[i] + 6] = 0.0
        self.park_unused()
        self.physics.forward()

    def object_positions(self) -> np.ndarray:
        """``[num_objects,3]`` body centres (parked slots report their parking spot)."""
        return self.physics.data.xpos[self._obj_body].copy()

    def object_quats(self) -> np.ndarray:
        return self.physics.data.xquat[self._obj_body].copy()

    # ------------------------------------------------------------------ robot
    def _need_robot(self) -> None:
        if not self.with_robot:
            raise RuntimeError("this scene was built with with_robot=False")

    def set_robot_qpos(self, qpos) -> None:
        """Put the arm at joint angles ``qpos`` [7] at rest, with the position servos holding it there."""
        self._need_robot()
        q = np.asarray(qpos, dtype=np.float64).reshape(7)
        d = self.physics.data
        d.qpos[self._arm_qadr] = q
        d.qvel[self._arm_vadr] = 0.0
        d.ctrl[self._arm_act] = q
        if self._act_adr.min() >= 0:
            d.act[self._act_adr] = q
        self.physics.forward()

    def park_robot(self) -> None:
        """Fold the arm up and back so it does not occlude the table (used for goal images)."""
        self.set_robot_qpos(panda_lib.PARK_QPOS)

    def robot_qpos(self) -> np.ndarray:
        self._need_robot()
        return self.physics.data.qpos[self._arm_qadr].copy()

    def ee_pos(self) -> np.ndarray:
        self._need_robot()
        return self.physics.data.site_xpos[self._ee_site].copy()

    def step(self, nstep: int = 1) -> None:
        mujoco.mj_step(self._mj_model, self._mj_data, nstep)

    # ------------------------------------------------------------------ cameras and rendering
    def camera_matrices(self, cameras: Sequence[CameraPose], height: int | None = None, width: int | None = None):
        """``extrinsics [V,4,4]`` (OpenCV camera-to-world) and ``intrinsics [V,3,3]`` float32 for these cameras."""
        h = height or self.image_size
        w = width or self.image_size
        ext = np.stack([np.asarray(c.extrinsics, dtype=np.float64) for c in cameras]).astype(np.float32)
        K = np.stack([intrinsics(c.fovy, h, w) for c in cameras]).astype(np.float32)
        return ext, K

    def _gl(self):
        if self._render_state is None:
            ctx = self.physics.contexts  # creates the GL context lazily: never touched by render=False users
            scene = mujoco.MjvScene(self._mj_model, maxgeom=max(200, 2 * self.physics.model.ngeom))
            opt = mujoco.MjvOption()
            for grp in range(6):
                opt.geomgroup[grp] = int(grp == _VISIBLE_GROUP)
                opt.sitegroup[grp] = 0
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            self._render_state = dict(ctx=ctx, scene=scene, opt=opt, cam=cam, pert=mujoco.MjvPerturb())
        return self._render_state

    @property
    def has_gl_context(self) -> bool:
        return self._render_state is not None

    def _place_cameras(self, cameras: Sequence[CameraPose]) -> None:
        m, d = self.physics.model, self.physics.data
        for v, cam in enumerate(cameras):
            cid = self._view_cam[v]
            ext = np.asarray(cam.extrinsics, dtype=np.float64)
            quat = _quat_from_cv_extrinsics(ext)
            m.cam_pos[cid] = ext[:3, 3]
            m.cam_quat[cid] = quat
            m.cam_fovy[cid] = cam.fovy
            # fixed cameras on the world body: their world pose is the model pose, no kinematics needed
            d.cam_xpos[cid] = ext[:3, 3]
            d.cam_xmat[cid] = np.stack([ext[:3, 0], -ext[:3, 1], -ext[:3, 2]], axis=1).reshape(-1)

    def render(self, cameras: Sequence[CameraPose], segmentation: bool = True,
               height: int | None = None, width: int | None = None):
        """Render the current state.

        Returns ``rgb [V,H,W,3] uint8`` and ``segmentation [V,H,W] uint8`` (0 background = table, floor, pedestal;
        1 robot; 2+i object slot i), or ``None`` for segmentation when ``segmentation=False``.
        """
        h = int(height or self.image_size)
        w = int(width or self.image_size)
        g = getattr(self.physics.model.vis, "global_")
        if w > g.offwidth or h > g.offheight:
            raise ValueError(f"image {h}x{w} exceeds the offscreen buffer {g.offheight}x{g.offwidth}; "
                             f"build the scene with a larger image_size")
        cameras = list(cameras)
        if not cameras:
            raise ValueError("render needs at least one camera")
        per_pass = max(1, min(self.max_views, g.offwidth // w))
        rgbs, segs = [], []
        for start in range(0, len(cameras), per_pass):
            rgb, seg = self._render_pass(cameras[start:start + per_pass], segmentation, h, w)
            rgbs.append(rgb)
            segs.append(seg)
        rgb = np.concatenate(rgbs) if len(rgbs) > 1 else rgbs[0]
        seg = (np.concatenate(segs) if len(segs) > 1 else segs[0]) if segmentation else None
        return rgb, seg

    def _render_pass(self, cameras, segmentation: bool, h: int, w: int):
        st = self._gl()
        n = len(cameras)
        self._place_cameras(cameras)
        scene, cam, con = st["scene"], st["cam"], st["ctx"].mujoco.ptr
        rgb_buf = np.empty((h, n * w, 3), dtype=np.uint8)
        seg_buf = np.empty((h, n * w, 3), dtype=np.uint8) if segmentation else None
        full = mujoco.MjrRect(0, 0, n * w, h)
        rects = [mujoco.MjrRect(v * w, 0, w, h) for v in range(n)]
        m, d = self._mj_model, self._mj_data

        def draw():
            cam.fixedcamid = int(self._view_cam[0])
            mujoco.mjv_updateScene(m, d, st["opt"], st["pert"], cam, mujoco.mjtCatBit.mjCAT_ALL, scene)
            passes = [(rgb_buf, False)] + ([(seg_buf, True)] if segmentation else [])
            for buf, seg_on in passes:
                scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = seg_on
                scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = seg_on
                for v in range(n):
                    cam.fixedcamid = int(self._view_cam[v])
                    mujoco.mjv_updateCamera(m, d, cam, scene)
                    mujoco.mjr_render(rects[v], scene, con)
                mujoco.mjr_readPixels(buf, None, full, con)
            scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = False
            scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False

        with st["ctx"].gl.make_current() as ctx:
            ctx.call(draw)
        rgb = rgb_buf[::-1].reshape(h, n, w, 3).transpose(1, 0, 2, 3)
        seg = None
        if segmentation:
            lut = self._segmentation_lut(scene)
            ids = seg_buf[::-1].astype(np.int32)
            ids = ids[..., 0] + (ids[..., 1] << 8) + (ids[..., 2] << 16)
            ids = np.minimum(ids, scene.ngeom + 1)
            seg = lut[ids].reshape(h, n, w).transpose(1, 0, 2)
        return np.ascontiguousarray(rgb), (np.ascontiguousarray(seg) if seg is not None else None)

    def _segmentation_lut(self, scene) -> np.ndarray:
        """Segment id (scene geom index + 1) -> label. The scene's geom list only changes with the visible geom set
        (``set_objects``), so the table is cached on that and rebuilt when the geom count differs."""
        key = (self._visibility_version, scene.ngeom)
        cached = self._render_state.get("lut")
        if cached is not None and cached[0] == key:
            return cached[1]
        lut = np.zeros(scene.ngeom + 2, dtype=np.uint8)
        for k in range(scene.ngeom):
            sg = scene.geoms[k]
            if sg.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                lut[sg.segid + 1] = self.geom_role[sg.objid]
        self._render_state["lut"] = (key, lut)
        return lut

    def close(self) -> None:
        if self._render_state is not None:
            self._render_state = None
        self.physics.free()
