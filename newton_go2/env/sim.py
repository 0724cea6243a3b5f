"""The physics core: N Go2 worlds on one shared terrain, stepped by SolverMuJoCo.

``Go2Sim`` builds the Newton model (the authored USD robot, replicated; one global ground shape),
the solver, the contact sensor and every per-env buffer once. ``step()`` runs one policy step
(actions -> 4 physics substeps -> contact forces -> base/joint state) as one CUDA graph on GPU and
as plain launches on CPU; ``reset(mask)`` re-spawns an arbitrary subset of worlds with masked kernels.
Per-env quantities are Warp arrays with zero-copy torch views in ``self.t``.
"""

from __future__ import annotations

import contextlib
import importlib
import os
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import warp as wp

from newton_go2.kernels import robot as rk
from newton_go2.kernels import terminations as kt
from newton_go2.kernels.commands import advance_counter_kernel
from newton_go2.scenes import go2

wp.config.quiet = True

# The Warp modules an env step loads that exist before the model is built (newton's, MuJoCo-Warp's
# and ours; the rest are kernels the solver makes for the model). A cold kernel cache compiles them
# one after another at their first launch; ``preload_kernels`` compiles them side by side first
# (2-core CPU, cold cache: these 24 in 67-73 s one by one, 34-40 s on 2 threads; a 4-env MTL env
# built in 120-126 s without the preload, 106-115 s with it; warm cache: 33-36 s either way).
STEP_MODULES = (
    "mujoco_warp._src.constraint", "mujoco_warp._src.derivative", "mujoco_warp._src.forward",
    "mujoco_warp._src.passive", "mujoco_warp._src.set_const", "mujoco_warp._src.smooth",
    "mujoco_warp._src.solver", "mujoco_warp._src.support", "newton._src.geometry.broad_phase_nxn",
    "newton._src.geometry.bvh", "newton._src.geometry.narrow_phase", "newton._src.sensors.sensor_contact",
    "newton._src.sim.articulation", "newton._src.sim.collide", "newton._src.solvers.mujoco.kernels",
    *(f"newton_go2.kernels.{m}" for m in ("commands", "contacts", "curriculum", "episode", "height_scan",
                                          "observations", "rewards", "robot", "terminations")),
)  # fmt: skip


def preload_kernels(device, max_workers: int | None = None) -> int:
    """Compile (or load from the kernel cache) ``STEP_MODULES`` on ``device`` in parallel threads;
    names a newton or MuJoCo-Warp release no longer has are skipped. Returns how many were loaded."""
    try:
        from warp._src.context import user_modules
    except ImportError:  # warp before its internals moved under warp._src
        from warp.context import user_modules

    modules = []
    for name in STEP_MODULES:
        with contextlib.suppress(ImportError):
            importlib.import_module(name)
        if name in user_modules:
            modules.append(user_modules[name])
    workers = max_workers or min(os.cpu_count() or 1, 16)
    wp.force_load(device=device, modules=modules, max_workers=workers)
    return len(modules)


def assign_saved(array: wp.array, value, name: str) -> None:
    """Write a saved host copy back into ``array``, refusing one of another shape (a checkpoint of
    another env size or task) by name."""
    value, want = np.asarray(value), array.numpy().shape  # vec3 and 2-d arrays: numpy's shape
    if value.shape != want:
        raise ValueError(f"saved episode state {name} has shape {value.shape}, this env's {want}")
    array.assign(value)


# Shapes whose contact forces the MDP reads, in slot order (see contact_forces_kernel).
CONTACT_SLOTS = (
    ("base", "trunk"),
    ("base", "head"),
    *[(f"{leg}_{part}", part) for leg in go2.LEGS for part in ("thigh", "calf")],
    *[(f"{leg}_calf", "foot") for leg in go2.LEGS],
)


@dataclass(frozen=True)
class SimCfg:
    """Physics settings (SPEC.md "Robot and simulation"); SI units.

    Actuation is MuJoCo's implicit PD position actuator (stiffness 25, damping 0.5) with the 23.5 N m
    effort limit as its force range, like the seed's Isaac Lab actuator: no passive joint damping or
    friction loss (go2.JOINT_DAMPING / JOINT_FRICTION are the reference model's facts, unused), and
    MuJoCo-Warp does not enforce the 30 rad/s velocity limit.
    """

    dt: float = 0.005  # physics step [s]
    substeps: int = 4  # physics steps per policy step (50 Hz policy)
    njmax: int = 160  # constraint rows per world (overflow is silent in MuJoCo-Warp: size generously)
    nconmax: int = 48  # contacts per world
    iterations: int = 10  # Newton-solver iterations (MuJoCo-Warp)
    ls_iterations: int = 20
    friction: float = 0.8  # MuJoCo has one sliding coefficient per geom (max-combined)
    armature: float = go2.JOINT_ARMATURE  # reflected rotor inertia [kg m^2]; keeps light links stable in float32
    spawn_height: float = go2.SPAWN_HEIGHT  # [m] above the origin
    spawn_xy_range: float = 0.5  # reset x, y ~ U(-r, r) [m]
    spawn_yaw_range: float = float(np.pi)  # reset yaw ~ U(-r, r) [rad]
    base_mass_range: tuple[float, float] = (-1.0, 3.0)  # added to the trunk at start-up [kg]
    seed: int = 0
    use_graph: bool = True  # capture the policy step as a CUDA graph (GPU only)
    # Newton's collision pipeline instead of MuJoCo's (heightfields: MuJoCo collides a foot against
    # one prism per cell, and a foot sunk deeper than half a 5 cm cell meets the prism's side walls)
    newton_contacts: bool = False
    contact_gap: float = 0.0  # [m] detection gap; each mm of it adds contacts (2 cm: 53 per robot on rough)
    reduce_contacts: bool = False  # Newton's contact reduction: costs more than the contacts it saves here
    origins: tuple = field(default=(), repr=False)  # per-env spawn origins (N, 3); empty = all at 0


# On a heightfield: more contacts and rows, and Newton's collision pipeline (see SimCfg.newton_contacts):
# with MuJoCo's prisms, random-action B1 rollouts launched robots at 1e8 m/s within 300 steps.
# Measured on the CPU (MTL, 32 envs): gap 0 and no reduction gives 7.5 contacts per robot (MuJoCo's own:
# 6), the same stance and foot forces as gap 2 cm with reduction (53 per robot), at half the step time.
HEIGHTFIELD_CFG = dict(njmax=400, nconmax=96, newton_contacts=True, contact_gap=0.0, reduce_contacts=False)
MUJOCO_HEIGHTFIELD_CONTACTS = dict(newton_contacts=False, contact_gap=0.0)  # the old path, for comparison


def _robot_builder(cfg: SimCfg):
    import newton
    from newton.solvers import SolverMuJoCo

    builder = newton.ModelBuilder(up_axis=newton.Axis.Z)
    SolverMuJoCo.register_custom_attributes(builder)
    builder.rigid_gap = cfg.contact_gap  # Newton's 10 cm default floods nconmax with inactive contacts
    builder.default_shape_cfg.mu = cfg.friction
    builder.add_usd(str(go2.shipped_usd_path()), enable_self_collisions=False)
    labels = [lbl.rsplit("/", 1)[-1] for lbl in builder.joint_label[1:]]
    if tuple(labels) != go2.JOINT_NAMES:
        raise RuntimeError(f"unexpected joint order from the USD importer: {labels}")
    for d in range(rk.ROOT_DOFS, builder.joint_dof_count):
        builder.joint_armature[d] = cfg.armature
    builder.joint_q[:7] = [0.0, 0.0, cfg.spawn_height, 0.0, 0.0, 0.0, 1.0]
    builder.joint_q[7:] = [go2.DEFAULT_JOINT_POS[n] for n in go2.JOINT_NAMES]
    return builder


class Go2Sim:
    """N replicated Go2 worlds; ``terrain`` is None (a plane at z = 0) or an object with
    ``heightfield_arrays() -> (heights (ny, nx), hx, hy, center_xy)``."""

    def __init__(self, num_envs: int, device: str = "cpu", cfg: SimCfg = SimCfg(), terrain=None):
        import newton
        from newton.sensors import SensorContact
        from newton.solvers import SolverMuJoCo

        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs, self.cfg = num_envs, cfg
        self.device = wp.get_device(device)
        preload_kernels(self.device)
        n = num_envs
        rng = np.random.default_rng(cfg.seed)

        robot = _robot_builder(cfg)
        scene = newton.ModelBuilder(up_axis=newton.Axis.Z)
        scene.rigid_gap = cfg.contact_gap
        scene.default_shape_cfg.mu = cfg.friction
        if terrain is None:
            scene.add_ground_plane()
        else:
            heights, hx, hy, (cx, cy) = terrain.heightfield_arrays()
            hf = newton.Heightfield(heights, heights.shape[0], heights.shape[1], hx=hx, hy=hy)
            scene.add_shape_heightfield(xform=wp.transform((cx, cy, 0.0), wp.quat_identity()), heightfield=hf)
        scene.replicate(robot, n)
        self.bodies_per_world = robot.body_count
        self.coords_per_world = robot.joint_coord_count
        self.dofs_per_world = robot.joint_dof_count
        # Start-up randomisation of the trunk mass (inertia scaled with it).
        extra = rng.uniform(*cfg.base_mass_range, size=n)
        for w in range(n):
            b = w * self.bodies_per_world
            m0 = scene.body_mass[b]
            scene.body_mass[b] = m0 + extra[w]
            scene.body_inertia[b] = scene.body_inertia[b] * float((m0 + extra[w]) / m0)
        self.base_mass = (np.asarray(go2.BASE.mass) + extra).astype(np.float32)
        self.model = model = scene.finalize(device=self.device)

        self.solver = SolverMuJoCo(
            model, njmax=cfg.njmax, nconmax=cfg.nconmax, iterations=cfg.iterations,
            ls_iterations=cfg.ls_iterations, cone="pyramidal", impratio=1.0,
            integrator="implicitfast", solver="newton", disable_sensors=True,
            use_mujoco_contacts=not cfg.newton_contacts,
        )  # fmt: skip
        # Iteration limits are a convergence matter, not a capacity overflow: keep MuJoCo-Warp from
        # printing them from the device every substep (a print storm costs more than the physics).
        import mujoco_warp as mjw

        self._convergence_bits = int(mjw.OverflowType.ITERATIONS) | int(mjw.OverflowType.LS_ITERATIONS)
        opt = self.solver.mjw_model.opt
        if hasattr(opt, "warn_overflow"):
            opt.warn_overflow = int(opt.warn_overflow) & ~self._convergence_bits
        self.state = model.state()
        self.control = model.control()
        self.collision = None
        if cfg.newton_contacts:
            self.collision = newton.CollisionPipeline(model, rigid_contact_max=cfg.nconmax * n,
                                                      reduce_contacts=cfg.reduce_contacts)  # fmt: skip
            self.contacts = self.collision.contacts()
        else:
            self.contacts = newton.Contacts(self.solver.get_max_contact_count(), 0, device=self.device)
        kinds = {self.solver.ObservableKind.CONTACT_F, self.solver.ObservableKind.OVERFLOW}
        self.observables = self.solver.observables(contacts=self.contacts, kinds=kinds)
        # Overflow is read after every substep (a world that dropped contacts in any of them is not
        # trustworthy); contact forces only after the last.
        self.overflow_observables = self.solver.observables(kinds={self.solver.ObservableKind.OVERFLOW})
        patterns = sorted({f"{go2.ROBOT_PRIM}/{body}/{shape}" for body, shape in CONTACT_SLOTS})
        self.contact_sensor = SensorContact(model, sensing_shapes=patterns, request_contact_attributes=False)
        self._slot_index = self._contact_slot_index()

        with wp.ScopedDevice(self.device):
            z = lambda *shape, dtype=float: wp.zeros(shape, dtype=dtype)  # noqa: E731
            self.actions, self.joint_target = z(n, rk.NUM_JOINTS), z(n, rk.NUM_JOINTS)
            self.default_joint_pos = wp.array([go2.DEFAULT_JOINT_POS[j] for j in go2.JOINT_NAMES], dtype=float)
            self.base_pos, self.base_lin_vel = z(n, dtype=wp.vec3), z(n, dtype=wp.vec3)
            self.base_ang_vel, self.projected_gravity = z(n, dtype=wp.vec3), z(n, dtype=wp.vec3)
            self.base_quat = z(n, dtype=wp.quat)
            self.joint_pos, self.joint_vel = z(n, rk.NUM_JOINTS), z(n, rk.NUM_JOINTS)
            self.base_force, self.thigh_calf_force, self.foot_force = z(n), z(n, 8), z(n, 4)
            origins = np.zeros((n, 3), np.float32) if len(cfg.origins) == 0 else np.asarray(cfg.origins, np.float32)
            self.origins = wp.array(origins, dtype=wp.vec3)
            self.spawn_xy_range = wp.array([cfg.spawn_xy_range], dtype=float)
            self.spawn_yaw_range = wp.full(n, cfg.spawn_yaw_range, dtype=float)  # per env (a multi-task env sets each)
            self.seed = wp.array([cfg.seed], dtype=wp.int32)
            self.capacity_overflow = z(n, dtype=wp.int32)  # per world: overflow bits of this policy step
            self.reset_counter = z(1, dtype=wp.int32)
            self.reset_mask = z(n, dtype=wp.int32)
            self.articulation_mask = z(n, dtype=wp.bool)
            self.world_mask = z(n + 1, dtype=wp.bool)

        self.t = SimpleNamespace(  # zero-copy torch views
            joint_q=wp.to_torch(self.state.joint_q).view(n, self.coords_per_world),
            joint_qd=wp.to_torch(self.state.joint_qd).view(n, self.dofs_per_world),
            **{k: wp.to_torch(getattr(self, k)) for k in (
                "actions", "base_pos", "base_quat", "base_lin_vel", "base_ang_vel", "projected_gravity",
                "joint_pos", "joint_vel", "base_force", "thigh_calf_force", "foot_force", "reset_mask")},
        )  # fmt: skip
        self.t.root_pose = self.t.joint_q[:, :7]

        self.reset_mask.fill_(1)
        self.reset()
        self.graph = None
        if cfg.use_graph and self.device.is_cuda:
            self.physics_step()  # warm-up: load every module before capture
            with wp.ScopedCapture(device=self.device) as capture:
                self.physics_step()
            self.graph = capture.graph
            self.reset_mask.fill_(1)
            self.reset()

    def _contact_slot_index(self) -> wp.array:
        """Map (env, slot) to the contact sensor's row, from shape labels and worlds (host, once)."""
        labels = self.model.shape_label
        worlds = self.model.shape_world.numpy()
        rows = {}
        for row, shape in enumerate(np.asarray(self.contact_sensor.sensing_indices)):
            body, part = labels[shape].split("/")[-2:]
            rows[(int(worlds[shape]), body, part)] = row
        index = np.array([[rows[(w, b, p)] for b, p in CONTACT_SLOTS] for w in range(self.num_envs)], np.int32)
        return wp.array(index, dtype=wp.int32, device=self.device)

    # --- the policy step -------------------------------------------------------------------------
    def physics_step(self):
        """Actions -> substeps -> contact forces -> robot state (what the CUDA graph holds)."""
        n, cfg = self.num_envs, self.cfg
        wp.launch(rk.apply_actions_kernel, dim=(n, rk.NUM_JOINTS),
                  inputs=[self.actions, self.default_joint_pos, go2.ACTION_SCALE, self.coords_per_world],
                  outputs=[self.control.joint_target_q, self.joint_target], device=self.device)  # fmt: skip
        for i in range(cfg.substeps):
            observed = self.observables if i == cfg.substeps - 1 else self.overflow_observables
            if self.collision is not None:
                self.collision.collide(self.state, self.contacts)
            self.solver.step(self.state, self.state, self.control, self.contacts, cfg.dt, observables=observed)
            wp.launch(kt.accumulate_overflow_kernel, dim=n, inputs=[observed.overflow, self._convergence_bits, int(i == 0)],
                      outputs=[self.capacity_overflow], device=self.device)  # fmt: skip
        self.contact_sensor.update(None, self.contacts, observables=self.observables)
        wp.launch(rk.contact_forces_kernel, dim=n, inputs=[self.contact_sensor.total_force, self._slot_index],
                  outputs=[self.base_force, self.thigh_calf_force, self.foot_force], device=self.device)  # fmt: skip
        self.update_robot_state()

    def update_robot_state(self):
        wp.launch(rk.robot_state_kernel, dim=self.num_envs,
                  inputs=[self.state.body_q, self.state.body_qd, self.model.body_com, self.state.joint_q,
                          self.state.joint_qd, self.default_joint_pos, self.bodies_per_world,
                          self.coords_per_world, self.dofs_per_world],
                  outputs=[self.base_pos, self.base_quat, self.base_lin_vel, self.base_ang_vel,
                           self.projected_gravity, self.joint_pos, self.joint_vel], device=self.device)  # fmt: skip

    def step(self):
        """One policy step: replay the graph on GPU, plain launches on CPU."""
        if self.graph is not None:
            wp.capture_launch(self.graph)
        else:
            self.physics_step()

    def reset(self):
        """Re-spawn the worlds flagged in ``reset_mask`` (int32, (N,)); other worlds are untouched.

        Kernels only (no host sync), so this can sit inside a captured graph.
        """
        import newton

        wp.launch(rk.reset_robot_kernel, dim=self.num_envs,
                  inputs=[self.reset_mask, self.origins, self.spawn_xy_range, self.spawn_yaw_range,
                          self.cfg.spawn_height, self.default_joint_pos, self.seed, self.reset_counter,
                          self.coords_per_world, self.dofs_per_world],
                  outputs=[self.state.joint_q, self.state.joint_qd, self.control.joint_target_q,
                           self.articulation_mask, self.world_mask], device=self.device)  # fmt: skip
        wp.launch(advance_counter_kernel, dim=1, outputs=[self.reset_counter], device=self.device)
        newton.eval_fk(self.model, self.state.joint_q, self.state.joint_qd, self.state, mask=self.articulation_mask)
        self.solver.reset(self.state, world_mask=self.world_mask, flags=0)
        self.update_robot_state()

    def episode_state(self) -> dict[str, np.ndarray]:
        """What each world carries from one policy step to the next, for a checkpoint: joint state,
        the action in force, its spawn origin, the reset stream's position and MuJoCo's acceleration
        warm start (every other buffer is recomputed from these by the next step). Host copies."""
        return {"joint_q": self.state.joint_q.numpy(), "joint_qd": self.state.joint_qd.numpy(),
                "actions": self.actions.numpy(), "origins": self.origins.numpy(),
                "reset_counter": self.reset_counter.numpy(),
                "qacc_warmstart": self.solver.mjw_data.qacc_warmstart.numpy()}  # fmt: skip

    def restore_episode_state(self, state: dict) -> None:
        """Put every world back where ``episode_state`` found it, bodies and robot state included
        (forward kinematics from the joints, as the solver's own step ends)."""
        import newton

        targets = {"joint_q": self.state.joint_q, "joint_qd": self.state.joint_qd, "actions": self.actions,
                   "origins": self.origins, "reset_counter": self.reset_counter,
                   "qacc_warmstart": self.solver.mjw_data.qacc_warmstart}  # fmt: skip
        for name, array in targets.items():
            assign_saved(array, state[name], name)
        newton.eval_fk(self.model, self.state.joint_q, self.state.joint_qd, self.state)
        self.update_robot_state()

    def close(self) -> None:
        """Free the worlds now; the sim is unusable afterwards. Newton's ``Model`` sits in reference
        cycles (its attribute specs and namespaces), so a dropped sim kept every array the model
        reaches (GBs on the full terrain, host or GPU) until Python's cyclic collector happened to run,
        and a process building sims in turn (evaluations, benchmarks) piled them up. Emptying the
        model breaks the cycles and reference counting frees it all at once (a ``gc.collect()`` would
        too, but costs 0.6 s a call once torch is loaded)."""
        model = self.__dict__.get("model")
        self.__dict__.clear()
        if model is not None:
            model.__dict__.clear()

    def overflow_worlds(self) -> int:
        """Number of worlds whose last policy step overflowed a capacity (contacts, constraint rows,
        ...) in any substep; iteration-limit bits are ignored. Host sync: call rarely."""
        return int(np.count_nonzero(self.capacity_overflow.numpy()))
