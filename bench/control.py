"""``progvlm bench control``: IK, Ruckig and the fine controller's per-cycle compute, side by side.

    progvlm bench control              # table
    progvlm bench control --json       # the table, then one JSON object as the last line

* IK: ``solve_ik`` on FK of random configurations, from random starts (cold) and from a
  configuration 0.05 rad away (warm, as in the executor); time, iterations, success.
* Ruckig: one 7-DoF jerk-limited joint trajectory between random configurations, and a
  straight Cartesian line (Ruckig path profile + IK at 10 ms knots).
* Per-cycle compute: the force-guarded insertion (approach, spiral search, insertion)
  run against :class:`~progvlm.bench.bore_plate.KinematicArmOnBorePlate` (a kinematic arm
  over a plate with a bore), timing everything the controller does per cycle except the
  robot call, against the 1 ms control period (goal <= 10 %).
"""

from __future__ import annotations

import argparse
import json
import threading
import time

import numpy as np
from progvlm.bench.bore_plate import KinematicArmOnBorePlate
from progvlm.common.errors import UnreachableError
from progvlm.edge.control import fine
from progvlm.edge.control.config import ControlConfig
from progvlm.edge.control.kinematics import Q_HOME, Fr3Kinematics
from progvlm.edge.control.motion import plan_cartesian_line, plan_joint_trajectory
from progvlm.edge.control.targets import tcp_down


def _pct(x: list[float], p: float) -> float:
    return float(np.percentile(np.asarray(x), p)) if x else float("nan")


def bench_ik(kin: Fr3Kinematics, n: int, rng: np.random.Generator) -> dict[str, float]:
    cold_t, cold_it, warm_t, warm_it, ok = [], [], [], [], 0
    for k in range(n):
        q_t = rng.uniform(kin.q_lower, kin.q_upper)
        T = kin.forward(q_t)
        t0 = time.perf_counter()
        try:
            res = kin.solve_ik(T, rng.uniform(kin.q_lower, kin.q_upper), seed=k)
            ok += 1
            cold_it.append(res.iterations)
        except UnreachableError:
            pass
        cold_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        res = kin.solve_ik(T, kin.clamp(q_t + rng.normal(0, 0.05, 7)), seed=k)
        warm_t.append(time.perf_counter() - t0)
        warm_it.append(res.iterations)
    return {
        "ik_cold_ms_p50": _pct(cold_t, 50) * 1e3, "ik_cold_ms_p95": _pct(cold_t, 95) * 1e3,
        "ik_cold_iters_mean": float(np.mean(cold_it)), "ik_cold_success": ok / n,
        "ik_warm_ms_p50": _pct(warm_t, 50) * 1e3, "ik_warm_ms_p95": _pct(warm_t, 95) * 1e3,
        "ik_warm_iters_mean": float(np.mean(warm_it)),
    }


def bench_ruckig(kin: Fr3Kinematics, n: int, rng: np.random.Generator) -> dict[str, float]:
    joint, line = [], []
    margin = 0.2 * (kin.q_upper - kin.q_lower)
    for _ in range(n):
        a, b = rng.uniform(kin.q_lower + margin, kin.q_upper - margin, (2, 7))
        joint.append(plan_joint_trajectory(a, b, 0.3).calc_time_s)
    T0 = kin.forward(Q_HOME)
    for _ in range(max(n // 10, 3)):
        T1 = T0.copy()
        T1[:3, 3] += rng.uniform(-0.1, 0.1, 3)
        line.append(plan_cartesian_line(kin, Q_HOME, T1, max_speed_mps=0.1, max_acc_mps2=1.0, max_jerk_mps3=20.0,
                                        dynamics_factor=0.3).calc_time_s)
    return {"ruckig_joint_us_p50": _pct(joint, 50) * 1e6, "ruckig_joint_us_p95": _pct(joint, 95) * 1e6,
            "cartesian_line_ms_p50": _pct(line, 50) * 1e3}


def bench_cycle(kin: Fr3Kinematics, config: ControlConfig) -> dict[str, float]:
    tip = 0.03
    T = tcp_down(np.array([0.5, 0.0, 0.02 + tip + 0.004]), 0.0)
    q = kin.solve_ik(T, Q_HOME).q
    robot = KinematicArmOnBorePlate(kin, q, tip, np.array([0.5 + 0.0011, 0.0009, 0.02]), 0.02)
    servo = fine.CartesianServo(robot, kin, q, T[:3, :3], threading.Event(), 1e9)
    t0 = time.perf_counter()
    meas = fine.insert(servo, config, T[:3, 3], np.array([0.0, 0.0, -1.0]), depth=0.012, max_force=15.0,
                       search="spiral", search_radius=0.003, expected_entry_tcp=np.array([0.5, 0.0, 0.02 + tip]),
                       dt=0.001)
    wall = time.perf_counter() - t0
    cycles = servo.stats.n
    per_cycle = (wall - robot.robot_s) / cycles
    c = robot.between_calls_s
    return {"cycles": cycles, "cycle_compute_us_mean": per_cycle * 1e6, "cycle_compute_us_p50": _pct(c, 50) * 1e6,
            "cycle_compute_us_p99": _pct(c, 99) * 1e6, "servo_step_us_p50": _pct(servo.stats.samples, 50) * 1e6,
            "cycle_fraction_of_1ms_p50": _pct(c, 50) / 1e-3, "cycle_fraction_of_1ms_mean": per_cycle / 1e-3,
            "insert_ok": bool(meas["entry_found"]), "search_offset_mm": float(meas["search_offset_m"]) * 1e3}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="progvlm bench control", description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=200, help="random IK targets and Ruckig problems")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args(argv)
    kin = Fr3Kinematics()
    rng = np.random.default_rng(args.seed)
    out: dict[str, float] = {}
    out.update(bench_ik(kin, args.n, rng))
    out.update(bench_ruckig(kin, args.n, rng))
    out.update(bench_cycle(kin, ControlConfig()))
    print("stage                          p50          p95 / other")
    print(f"IK cold (random start)   {out['ik_cold_ms_p50']:8.2f} ms  {out['ik_cold_ms_p95']:8.2f} ms   "
          f"{out['ik_cold_iters_mean']:.0f} iters, {out['ik_cold_success']:.1%} solved")
    print(f"IK warm (0.05 rad off)   {out['ik_warm_ms_p50']:8.2f} ms  {out['ik_warm_ms_p95']:8.2f} ms   "
          f"{out['ik_warm_iters_mean']:.1f} iters")
    print(f"Ruckig 7-DoF trajectory  {out['ruckig_joint_us_p50']:8.1f} us  {out['ruckig_joint_us_p95']:8.1f} us")
    print(f"Cartesian line (plan)    {out['cartesian_line_ms_p50']:8.2f} ms")
    print(f"fine cycle compute       {out['cycle_compute_us_p50']:8.1f} us  {out['cycle_compute_us_p99']:8.1f} us p99 "
          f"  p50 = {out['cycle_fraction_of_1ms_p50']:.1%} of the 1 ms period (goal <= 10%); mean "
          f"{out['cycle_compute_us_mean']:.1f} us; IK step alone {out['servo_step_us_p50']:.1f} us; "
          f"{int(out['cycles'])} cycles")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
