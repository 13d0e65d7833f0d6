"""N humanoids' simulator state as arrays, stepped by MuJoCo's C rollout on a native thread pool.

Why not N MjData stepped from Python threads: reading N MjData back into arrays took ~3 ms
per control step at 64 envs (one Python attribute access per field per env), which held
the batched env to 0.58-0.70 of bare physics. Here the whole state lives in arrays —
``state`` (mjSTATE_FULLPHYSICS), ``control`` (ctrl + the stones' mocap poses), ``warmstart``
— and one ``mujoco.rollout`` call steps every env 4 substeps on C threads, writing the
next states and the sensor readings the task needs (root and feet poses, foot-stone
contacts; see :func:`load_model`) straight into arrays. Measured in
``benchmarks/humanoid_vec_env.py``.

One stepping rule serves the single env (N = 1, on the calling thread) and the batched env,
so both produce the same numbers. The rule differs from calling ``mj_step`` in one place:
rollout cannot hand back ``qacc_warmstart`` (the constraint solver's initial guess), so it
is carried over as the last substep's velocity change / dt. The solver converges from any
guess to its tolerance, so this only moves results at that level; measured over 200
control steps of 64 falling bodies, the final heights agree with continuous ``mj_step`` to
1e-12 m (a zero guess: 1e-4 m).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout
from numba import njit

from chunkrl.envs.humanoid_stones.stones import N_SLOTS, STONE_HALF

SUBSTEPS = 4  # physics steps of 1/240 s per control step
FEET = ("right_foot", "left_foot")
ROOT = "chest"
FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
# Sensor layout written by load_model and read by StonesTask.read; the contact counts follow.
SENSOR_ROOT_POS, SENSOR_FEET_POS, SENSOR_ROOT_QUAT = slice(0, 3), slice(3, 9), slice(9, 13)
SENSOR_FEET_COM = slice(13, 19)
"""Both feet's centres of mass (the inertial frames): the points ALLSTEPS's ``feet_xyz`` reads
(PyBullet's link position is the link's centre of mass), used by the "tall" rule (task.py)."""
SENSOR_CONTACTS_START = 19
CONTROL = int(mujoco.mjtState.mjSTATE_CTRL.value | mujoco.mjtState.mjSTATE_MOCAP_POS.value
              | mujoco.mjtState.mjSTATE_MOCAP_QUAT.value)


def hinge_joints(model: mujoco.MjModel) -> list[int]:
    """The hinge joints' ids in model order: the layout of the observation's joint blocks."""
    return [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]


def lowest_point(model: mujoco.MjModel, data: mujoco.MjData, geoms) -> float:
    """The lowest world z of the capsules and spheres ``geoms`` in ``data``'s pose (its geom frames:
    after mj_kinematics or mj_forward)."""
    geoms = np.asarray(geoms, np.int64).reshape(-1)
    kind = model.geom_type[geoms]
    capsule, sphere = kind == mujoco.mjtGeom.mjGEOM_CAPSULE, kind == mujoco.mjtGeom.mjGEOM_SPHERE
    if not np.all(capsule | sphere):
        g = geoms[~(capsule | sphere)][0]
        raise ValueError(f"geom {g}: lowest_point takes capsules and spheres, not type {int(model.geom_type[g])}")
    size = model.geom_size[geoms]
    # a capsule's lowest point: the lower end of its axis (half length size[1] along the frame's z), less the radius
    half = np.where(capsule, np.abs(data.geom_xmat[geoms, 8]) * size[:, 1], 0.0)
    return float(np.min(data.geom_xpos[geoms, 2] - half - size[:, 0], initial=np.inf))


def sensor_contacts(n_slots: int) -> slice:
    """Where the (foot, stone slot) contact counts lie in sensordata, foot-major (2 x n_slots)."""
    return slice(SENSOR_CONTACTS_START, SENSOR_CONTACTS_START + 2 * n_slots)


def load_model(xml_path, n_slots: int = N_SLOTS, sensors: bool = True) -> mujoco.MjModel:
    """The humanoid of ``xml_path`` plus ``n_slots`` stone slots and (``sensors``) the task's sensors.

    Stones: mocap boxes "stone0".."stone{n_slots-1}", the last bodies, which the task
    recycles along the sequence (stones.py, "Stone slots"). Sensors, in the order
    ``StonesTask.read`` expects: framepos of the root and both feet (3 x 3), framequat of
    the root (4) — of the body frames ("xbody") —, framepos of both feet's inertial frames
    (objtype "body": their centres of mass, 2 x 3), then one contact sensor per (foot, slot) counting their contacts
    (2 x n_slots). Sensors only read the state, so physics is unchanged; both are added
    here so that the file stays the body.
    """
    if n_slots < 1:
        raise ValueError(f"n_slots must be >= 1, got {n_slots}")
    text = Path(xml_path).read_text()
    if "<sensor" in text or 'name="stone' in text:
        raise ValueError(f"{xml_path} already declares sensors or stones; load_model adds its own")
    size = " ".join(f"{h:g}" for h in STONE_HALF)
    stones = "".join(f'    <body name="stone{k}" mocap="true" pos="{0.8 * k:.2f} 0 {-STONE_HALF[2]:g}">\n'
                     f'      <geom name="stone{k}" class="stone" type="box" size="{size}" '
                     f'rgba="{0.55 + 0.1 * (k % 2):.2f} 0.5 0.45 1"/>\n    </body>\n' for k in range(n_slots))
    text = text.replace("  </worldbody>", stones + "  </worldbody>")
    if sensors:
        lines = [f'<framepos objtype="xbody" objname="{b}"/>' for b in (ROOT, *FEET)]
        lines.append(f'<framequat objtype="xbody" objname="{ROOT}"/>')
        lines += [f'<framepos objtype="body" objname="{b}"/>' for b in FEET]
        lines += [f'<contact body1="{f}" geom2="stone{k}" num="1" data="found"/>' for f in FEET for k in range(n_slots)]
        text = text.replace("</mujoco>", "<sensor>\n" + "\n".join(lines) + "\n</sensor>\n</mujoco>")
    model = mujoco.MjModel.from_xml_string(text)
    if sensors:
        assert model.nsensordata == sensor_contacts(n_slots).stop, "sensor layout constants out of step"
    return model


@njit(cache=True)
def _take_last(out_state, out_sensor, qv0, nv, dt, state, sensordata, warmstart, complete):
    """After a rollout of (n, SUBSTEPS, .) states and sensor readings: each row's last state and
    sensors, its solver guess (the last substep's velocity change / dt, see the module
    docstring) and whether the clock advanced by all substeps, in place. Compiled: as numpy
    code on the (100, 4, 62) arrays it was ~60 us per batched step, ~0.8 % of it
    (benchmarks/humanoid_vec_env.py, session 28)."""
    last = out_state.shape[1] - 1
    for i in range(out_state.shape[0]):
        # Rollout stops a trajectory at its first warning (and BADQACC resets time to 0),
        # so a step that did not advance the clock by SUBSTEPS dt did not simulate normally.
        complete[i] = abs(out_state[i, last, 0] - (state[i, 0] + (last + 1) * dt)) < 0.5 * dt
        for j in range(nv):
            warmstart[i, j] = (out_state[i, last, qv0 + j] - out_state[i, last - 1, qv0 + j]) / dt
        for j in range(out_state.shape[2]):
            state[i, j] = out_state[i, last, j]
        for j in range(out_sensor.shape[2]):
            sensordata[i, j] = out_sensor[i, last, j]


@njit(cache=True)
def _set_mocap(control, rows, mocap, pos, quat, nu, nmocap):
    """control[rows[j], every substep] := mocap body mocap[j] at pos[j], quat[j] (the CONTROL
    layout: ctrl (nu), then every mocap_pos (3 nmocap), then every mocap_quat). Compiled: as 7
    numpy scatters it was ~45 us per batched step with arrivals, ~0.6 % of it (session 28)."""
    for r in range(len(rows)):
        i, m = rows[r], mocap[r]
        for s in range(control.shape[1]):
            for k in range(3):
                control[i, s, nu + 3 * m + k] = pos[r, k]
            for k in range(4):
                control[i, s, nu + 3 * nmocap + 4 * m + k] = quat[r, k]


class BatchPhysics:
    """``n`` simulators of one model as arrays; :meth:`step` advances all one control step."""

    def __init__(self, model: mujoco.MjModel, n: int, threads: int = 2):
        if n < 1 or threads < 1:
            raise ValueError("n and threads must be >= 1")
        m = self.model = model
        self.n = n
        self.nq, self.nv, self.nu = m.nq, m.nv, m.nu
        nstate, ncontrol = mujoco.mj_stateSize(m, FULLPHYSICS), mujoco.mj_stateSize(m, CONTROL)
        self.state = np.zeros((n, nstate))  # time, qpos, qvel (no act, no plugin state in this model)
        self.warmstart = np.zeros((n, self.nv))
        # Controls per substep; rows repeat (zero-order hold over the 4 substeps).
        self.control = np.zeros((n, SUBSTEPS, ncontrol))
        self.sensordata = np.zeros((n, m.nsensordata))
        self.complete = np.ones(n, bool)
        """False where the last step did not run all substeps (a MuJoCo warning, e.g. BADQACC)."""
        self._out_state = np.zeros((n, SUBSTEPS, nstate))
        self._out_sensor = np.zeros((n, SUBSTEPS, m.nsensordata))
        pool = threads if (threads > 1 and n > 1) else 0  # 0: run on the calling thread
        self._rollout = rollout.Rollout(nthread=pool)
        self._datas = [mujoco.MjData(m) for _ in range(max(pool, 1))]
        self._models = [m] * n
        # Envs per pool job: 4 jobs per thread balance envs whose contacts cost more
        # (16 envs falling: 18.0k control steps/s against 15.9k with one job per thread).
        self.chunk = max(1, n // (4 * max(pool, 1)))
        self._qvel = slice(1 + self.nq, 1 + self.nq + self.nv)
        self._dt = m.opt.timestep

    # ---- views ----------------------------------------------------------------------------
    @property
    def qpos(self) -> np.ndarray:
        return self.state[:, 1:1 + self.nq]

    @property
    def qvel(self) -> np.ndarray:
        return self.state[:, self._qvel]

    @property
    def time(self) -> np.ndarray:
        return self.state[:, 0]

    # ---- stepping -------------------------------------------------------------------------
    def step(self, actions: np.ndarray, data: mujoco.MjData | None = None) -> None:
        """Hold ``actions`` (n, nu) for SUBSTEPS physics steps.

        ``data``: for n = 1 only, the MjData to step in (it then holds the full simulation
        afterwards, contacts included: the single env renders from it).
        """
        if data is not None and self.n != 1:
            raise ValueError("stepping in a given MjData needs n = 1")
        datas = self._datas if data is None else [data]
        self.control[:, :, :self.nu] = actions[:, None, :]
        self._rollout.rollout(self._models, datas, self.state, self.control, control_spec=CONTROL,
                              skip_checks=True, nstep=SUBSTEPS, initial_warmstart=self.warmstart,
                              state=self._out_state, sensordata=self._out_sensor, chunk_size=self.chunk)
        _take_last(self._out_state, self._out_sensor, 1 + self.nq, self.nv, self._dt, self.state, self.sensordata,
                   self.warmstart, self.complete)

    def set_mocap(self, rows: np.ndarray, mocap: np.ndarray, pos: np.ndarray, quat: np.ndarray,
                  data: mujoco.MjData | None = None) -> None:
        """Move mocap body ``mocap[j]`` of row ``rows[j]`` to ``pos[j]``, ``quat[j]`` from the next step on.

        ``data`` (n = 1 only): the MjData stepped by :meth:`step`, which is the source of the
        row's controls at each single-env step, so it is moved too.
        """
        rows = np.ascontiguousarray(rows, np.int64).reshape(-1)
        mocap_rows = np.ascontiguousarray(np.broadcast_to(mocap, rows.shape), np.int64)
        _set_mocap(self.control, rows, mocap_rows, np.ascontiguousarray(pos, np.float64).reshape(-1, 3),
                   np.ascontiguousarray(quat, np.float64).reshape(-1, 4), self.nu, self.model.nmocap)
        if data is not None:
            if self.n != 1:
                raise ValueError("moving stones in a given MjData needs n = 1")
            data.mocap_pos[mocap], data.mocap_quat[mocap] = pos, quat

    # ---- moving rows between arrays and MjData ------------------------------------------
    def load(self, i: int, data: mujoco.MjData, warmstart: bool = True) -> None:
        """Row ``i`` := ``data``'s state, controls, stone poses and sensor readings.

        ``data`` must be up to date (``mj_forward`` called). ``warmstart=False`` keeps
        row i's carried-over solver guess (the single env, whose MjData is stepped by
        :meth:`step` too).
        """
        mujoco.mj_getState(self.model, data, self.state[i], FULLPHYSICS)
        c = np.empty(self.control.shape[2])
        mujoco.mj_getState(self.model, data, c, CONTROL)
        self.control[i] = c
        if warmstart:
            self.warmstart[i] = data.qacc_warmstart
        self.sensordata[i] = data.sensordata
        self.complete[i] = True

    def get_row(self, i: int) -> dict:
        """A copy of row ``i``: state, controls (stone poses included), solver guess, sensors."""
        return {"state": self.state[i].copy(), "control": self.control[i].copy(),
                "warmstart": self.warmstart[i].copy(), "sensordata": self.sensordata[i].copy()}

    def set_row(self, i: int, row: dict) -> None:
        """Row ``i`` := a row taken by :meth:`get_row` (of this batch or another of the same model)."""
        self.state[i], self.control[i] = row["state"], row["control"]
        self.warmstart[i], self.sensordata[i] = row["warmstart"], row["sensordata"]
        self.complete[i] = True

    def close(self) -> None:
        if self._rollout is not None:
            self._rollout.close()
            self._rollout = None
