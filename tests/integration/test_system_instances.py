"""Several vehicles (issue 6, item 6): ``--instances 3`` side by side, no cross-talk.

Three vehicles started the way ``uam-sitl up --instances 3`` starts them, each flying its own mission
(vehicle i flies to and holds x = 0.5 i m north, 1 + 0.5 i m up). Each is reached on its own API port, answers with
its own system id, and flies to its own target; on the bus each namespace ``uam/S/...`` carries its own
time series, and each arm controller answers only its own plant.
"""

from __future__ import annotations

import time

import pytest

from uam_sitl.scenario.sequence import Target

from .conftest import ZenohTap, logged_counters, start_paper_mission, vehicle_link

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

N = 3
HOLD_US = 20_000_000
SETTLED_SIM_MS = 8_000  # look at the vehicles this long after their arming tick
TOLERANCE_M = 0.2


def target(i: int) -> Target:
    return Target(0, 0.5 * i, 0.0, -(1.0 + 0.5 * i), 0.0, 0.0, 0.0)


def test_three_vehicles_fly_their_own_missions_without_cross_talk(sitl_stack):
    stack = sitl_stack(instances=N, speed="max", ready_timeout=90)
    eps = [stack.endpoints(i) for i in range(N)]
    assert len({e.sysid for e in eps}) == N
    assert len({e.sim_port for e in eps}) == len({e.api_port for e in eps}) == len({e.api_local_port for e in eps}) == N
    assert len({e.ns for e in eps}) == N

    keys = ["uam/*/arm/state", "uam/*/arm/torque", "uam/*/vehicle/state"]
    with ZenohTap(stack.zenoh_endpoint, keys, stack.zenoh_config_file()) as ztap:
        links = [vehicle_link(stack, i) for i in range(N)]
        try:
            for i, link in enumerate(links):
                start_paper_mission(link, [target(i)], HOLD_US)
            # read every link until each vehicle is SETTLED_SIM_MS past its arming (the socket may still
            # hold telemetry from before it: count from the first position after an armed HEARTBEAT)
            first, last, armed = [None] * N, [None] * N, [False] * N
            deadline = time.monotonic() + 90
            while any(l is None or f is None or l.time_boot_ms - f.time_boot_ms < SETTLED_SIM_MS
                      for f, l in zip(first, last)):
                assert time.monotonic() < deadline, "the vehicles did not fly for 8 s of sim time within 90 s"
                for i, link in enumerate(links):
                    for m in link.next_messages(0.01):
                        if m.get_type() == "HEARTBEAT" and link.armed():
                            armed[i] = True
                        if m.get_type() == "LOCAL_POSITION_NED" and armed[i]:
                            first[i] = first[i] or m
                            last[i] = m
            for i, (link, pos) in enumerate(zip(links, last)):
                tgt = target(i)
                assert pos.get_srcSystem() == eps[i].sysid
                assert abs(pos.z - tgt.z) < TOLERANCE_M and abs(pos.x - tgt.x) < TOLERANCE_M, \
                    f"vehicle {eps[i].sysid} at ({pos.x:.2f}, {pos.y:.2f}, {pos.z:.2f}), target {tgt}"
                # nothing from another vehicle arrived on this vehicle's port
                assert link.counters["other_system"] == 0, f"cross-talk on the API port of {eps[i].sysid}"
                assert link.armed()
        finally:
            for link in links:
                link.close()
        # Zenoh: each namespace on its own
        for i, ep in enumerate(eps):
            states = set(ztap.times(ep.key_arm_state))
            torques = set(ztap.times(ep.key_arm_torque))
            assert len(states) > 100 and len(torques) > 100, f"{ep.ns}: no traffic on its own keys"
            with ztap.lock:
                last = [v for k, _, _, v in ztap.samples if k == ep.key_vehicle_state][-1]
            # vehicle/state is in the model frame (NWU z-up): its own target, not a neighbour's
            x_n, z_up = last.pose[0], last.pose[2]
            assert abs(z_up - (-target(i).z)) < TOLERANCE_M and abs(x_n - target(i).x) < TOLERANCE_M, \
                f"{ep.ns}: vehicle state x {x_n:.2f} z {z_up:.2f}"
    assert ztap.bad == 0
    # each plant got the torques of its own arm controller only: one per step, none for another step
    # (a torque from another vehicle's controller would arrive stale or twice), and each arm controller
    # saw one plant (no duplicate or time-reset arm states from a second publisher on its key)
    stack.stop()  # the processes log their counters on SIGTERM (exit codes: test_system_faults)
    for ep in eps:
        sim = logged_counters(stack.run_dir / f"sim-{ep.sysid}.log")
        arm = logged_counters(stack.run_dir / f"arm-{ep.sysid}.log")
        assert sim["stale_torque"] == 0 and sim["bad_torque"] == 0, (ep.ns, sim)
        assert sim["torque_received"] >= sim["torque_in_lockstep"] > 100, (ep.ns, sim)
        assert arm["duplicate_arm_state"] == 0 and arm["time_reset"] == 0, (ep.ns, arm)
        # every state answered (the very last one may arrive while the controller stops)
        assert arm["arm_states"] - arm["torques"] in (0, 1), (ep.ns, arm)
