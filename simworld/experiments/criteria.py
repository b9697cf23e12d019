"""Pass criteria per fault kind (pure): what a run must show to pass, and their wording for
the report. Every fleet run must also have 0 crashes, no robot moved after its drive watchdog
stopped it, and no robot faster than v_max."""

from __future__ import annotations

import math

from simworld.experiments.suite import Run

#: Relative final-cost tolerance against the fault-free run of the same seed.
COST_TOL = 0.05
#: Rejection reasons that do not show a hostile attack was caught: an impostor of a member
#: makes the member count ``duplicate_id``, and the others count its states that pass every
#: bound as ``epoch_conflict`` (or ``replay``), whatever the impostor sends.
IMPERSONATION_REASONS = ("duplicate_id", "epoch_conflict", "replay")
#: Loss probability and latency (s) up to which the final cost must be within COST_TOL; beyond,
#: the cost is reported as a curve, not judged.
LOSS_TARGET = 0.30
LATENCY_TARGET_S = 0.20
JITTER_TARGET_S = 0.20
#: A frozen robot's peers must drop it within this long (lease 1 s plus a control period or so).
FREEZE_DETECT_S = 2.0
KILL_DETECT_S = 1.5
#: Serial rig: device loss seen, and the base stopped after the watchdog fired, within this.
SERIAL_LIMIT_MS = 100.0
#: An injector must reach this fraction of its requested rate.
RATE_FRACTION = 0.95
#: Relative final-cost tolerance under the hostile peer (issue 18).
HOSTILE_COST_TOL = 0.10

_COST = (f"final cost <= {1 + COST_TOL:.2f} x the fault-free run of the same seed (in goal "
         "mode, the swaps: every robot at its goal instead)")
COMMON = ("0 crashes (no process exited non-zero unasked, none had to be SIGKILLed); "
          "`moved_after_watchdog` = 0; maximum robot speed <= v_max; 0 contacts between robot "
          "bodies (issue 15's guarantee)")

#: The criterion of each kind, as the report states it.
TEXT = {
    "none": "the fault-free reference of each seed: " + COMMON,
    "loss": f"{_COST} for loss <= {LOSS_TARGET:.0%} (beyond: reported, not judged)",
    "latency": f"{_COST} for latency <= {LATENCY_TARGET_S * 1e3:.0f} ms (beyond: reported)",
    "jitter": f"{_COST} for jitter <= {JITTER_TARGET_S * 1e3:.0f} ms with reordering "
              "(beyond: reported)",
    "partition": f"{_COST}, measured after the partition healed",
    "kill": f"the peers drop the robot within {KILL_DETECT_S:g} s, the survivors' cells absorb "
            "its area (98%) and every survivor gets within 0.1 m of its new centroid (and stays)",
    "freeze": f"a freeze longer than the lease: the peers drop the robot within "
              f"{FREEZE_DETECT_S:g} s (lease expiry) and take it back after SIGCONT; any "
              f"freeze: {_COST}",
    "restart": f"the peers drop the robot, take the new process back, and {_COST}",
    "duplicate_id": f"the genuine agent sees the impostor (`duplicate_id` > 0) and {_COST}",
    "spoof": f"the spoofed messages are rejected (> 0 rejections) or seen as a duplicate id, "
             f"and {_COST}",
    "nan_state": f"the NaN/inf states are rejected (> 0 rejections) and {_COST}",
    "flood": f"the injector sends at least {RATE_FRACTION:.0%} of min(its rate, 10,000) "
             f"messages/s, its messages are rejected (> 0) and {_COST}",
    "hostile": "from the world's true poses: no robot body outside the workspace "
               "(`max_outside_m` <= 0) and none touching another (`min_gap_m` > 0); final "
               f"cost within {HOSTILE_COST_TOL:.0%} of the fault-free run of the same seed, "
               "both as recorded (H0, from the agents' states) and from the true poses (the "
               "Voronoi cost of the true generator points, which no state can corrupt); "
               "every attack ran to its end, every agent published a status after each, and "
               "each attack moved a rejection counter (`rej_<reason>`; not counting "
               + ", ".join(f"`{r}`" for r in IMPERSONATION_REASONS) + ", which an impostor "
               "causes whatever it sends)",
    "serial_loss": f"the bridge sees the device loss within {SERIAL_LIMIT_MS:.0f} ms, "
                   "reconnects, sends a stop first after reconnecting, drives again, and the "
                   f"base receives a stop within {SERIAL_LIMIT_MS:.0f} ms of the bridge's "
                   "command watchdog firing (agent frozen while driving), with no drive "
                   "command after it; bridge and agent exit 0",
}


def _check(name: str, ok: bool, value) -> dict:
    return {"check": name, "ok": bool(ok), "value": value}


def _cost(m: dict) -> dict:
    """The final cost against the fault-free run; in goal mode (``goals`` > 0: the robots
    drive to given goals, and the coverage cost only follows the weights' estimates), every
    robot at its goal instead."""
    goals = m.get("goals")
    if goals:
        reached = m.get("goals_reached")
        return _check("goals_reached = goals", reached == goals, f"{reached} of {goals}")
    r = m.get("cost_ratio")
    return _check(f"cost_ratio <= {1 + COST_TOL:.2f}", r is not None and r <= 1 + COST_TOL, r)


def _le(m: dict, key: str, limit: float) -> dict:
    v = m.get(key)
    return _check(f"{key} <= {limit:g}", v is not None and v <= limit, v)


def _some(m: dict, key: str) -> dict:
    v = m.get(key)
    return _check(f"{key} measured", v is not None, v)


def _within(m: dict, key: str, tol: float) -> dict:
    """``key`` within ``tol`` of 1 on both sides: a corrupted record can make a cost too low
    as well (weights of 1e300 round H0 to 0)."""
    v = m.get(key)
    return _check(f"{1 - tol:.2f} <= {key} <= {1 + tol:.2f}",
                  v is not None and abs(v - 1.0) <= tol + 1e-12, v)


def _hostile(run: Run, m: dict) -> list[dict]:
    """The hostile peer's checks (TEXT["hostile"])."""
    gap, outside = m.get("min_gap_m"), m.get("max_outside_m")
    phases = m.get("hostile_phases") or []
    want = list(run.extra.get("attacks", ()))
    ran = [p["attack"] for p in phases if p.get("complete")]
    missing = [a for a in want if a not in ran]
    silent = sorted({a for p in phases for a in p.get("silent", ())})
    counted = attacks_counted(phases)
    uncounted = [a for a in want if counted.get(a, 0) <= 0]
    return [_check("max_outside_m <= 0", outside is not None and outside <= 0.0, outside),
            _check("min_gap_m > 0", gap is not None and gap > 0.0, gap),
            _within(m, "cost_ratio", HOSTILE_COST_TOL),
            _within(m, "true_cost_ratio", HOSTILE_COST_TOL),
            _check("every attack ran", bool(want) and not missing,
                   "all" if want and not missing else
                   "none recorded" if not phases else f"missing {', '.join(missing)}"),
            _check("every agent reported after each attack", bool(phases) and not silent,
                   "all" if phases and not silent else
                   "none recorded" if not phases else f"silent {silent}"),
            _check("every attack counted under a rejection reason", bool(want) and not uncounted,
                   "all" if want and not uncounted else f"not counted: {', '.join(uncounted)}")]


def judge(run: Run, m: dict, error: str | None, lease_s: float = 1.0) -> list[dict]:
    """The checks of one run (a list of {check, ok, value}); ``lease_s``: the fleet's Zenoh
    lease (a shorter freeze need not be detected)."""
    if error is not None:
        return [_check("run completed", False, error)]
    k = run.kind
    # Every kind but kill (and the baseline) has a severity; NaN compares false for those two.
    sev = math.nan if run.severity is None else run.severity
    if k == "serial_loss":
        return [_le(m, "loss_detect_ms", SERIAL_LIMIT_MS),
                _check("reconnected", bool(m.get("reconnected")), m.get("reconnected")),
                _check("stop first after reconnect", bool(m.get("stop_first_after_reconnect")),
                       m.get("stop_first_after_reconnect")),
                _check("drives again", m.get("resumed_s") is not None, m.get("resumed_s")),
                _check("driving when the agent froze", bool(m.get("driving_at_freeze")),
                       m.get("driving_at_freeze")),
                _le(m, "watchdog_stop_ms", SERIAL_LIMIT_MS),
                _check("moved_after_watchdog = 0", m.get("moved_after_watchdog") == 0,
                       m.get("moved_after_watchdog")),
                _check("crashes = 0", m.get("crashes") == 0, m.get("crashes"))]
    out = [_check("crashes = 0", m.get("crashes") == 0, m.get("crashes")),
           _check("moved_after_watchdog = 0", m.get("moved_after_watchdog") == 0,
                  m.get("moved_after_watchdog")),
           _check("max_speed <= v_max", m.get("max_speed_m_s", 0.0) <=
                  m.get("v_max_m_s", 0.0) * (1 + 1e-6), m.get("max_speed_m_s"))]
    if "contacts" in m:  # rows of older campaigns have no count: judged as they were
        out.append(_check("contacts = 0", m["contacts"] == 0, m["contacts"]))
    if k == "loss" and sev <= LOSS_TARGET + 1e-9:
        out.append(_cost(m))
    elif k == "latency" and sev <= LATENCY_TARGET_S + 1e-9:
        out.append(_cost(m))
    elif k == "jitter" and sev <= JITTER_TARGET_S + 1e-9:
        out.append(_cost(m))
    elif k == "partition":
        out.append(_cost(m))
    elif k == "kill":
        out += [_le(m, "detect_s", KILL_DETECT_S), _some(m, "absorbed_s"),
                _some(m, "reconverge_s")]
    elif k == "freeze":
        if sev > lease_s:
            out += [_le(m, "detect_s", FREEZE_DETECT_S), _some(m, "rejoin_s")]
        out.append(_cost(m))
    elif k == "restart":
        out += [_some(m, "detect_s"), _some(m, "rejoin_s"), _cost(m)]
    elif k == "duplicate_id":
        out += [_check("duplicate_id_seen > 0", m.get("duplicate_id_seen", 0) > 0,
                       m.get("duplicate_id_seen")), _cost(m)]
    elif k == "spoof":
        seen = m.get("messages_rejected", 0) + m.get("duplicate_id_seen", 0)
        out += [_check("rejected + duplicate_id_seen > 0", seen > 0, seen), _cost(m)]
    elif k == "hostile":
        out += _hostile(run, m)
    elif k in ("nan_state", "flood"):
        out.append(_check("messages_rejected > 0", m.get("messages_rejected", 0) > 0,
                          m.get("messages_rejected")))
        if k == "flood":
            rate = m.get("injector_rate_per_s")
            want = RATE_FRACTION * min(sev, 10000.0)
            out.append(_check(f"injector rate >= {want:g}/s", rate is not None and rate >= want,
                              rate))
        out.append(_cost(m))
    if m.get("gossip") == "local":  # the certificate held, and the injected messages arrived
        out.append(_check("uncertified_steps = 0", m.get("uncertified_steps") == 0,
                          m.get("uncertified_steps")))
        if k in ("spoof", "flood", "nan_state", "hostile"):
            out.append(_check("agent_rejections > 0", m.get("agent_rejections", 0) > 0,
                              m.get("agent_rejections")))
    return out


def attacks_counted(phases: list[dict]) -> dict[str, int]:
    """Per attack, the rejections it moved other than IMPERSONATION_REASONS."""
    out: dict[str, int] = {}
    for p in phases:
        n = sum(int(v) for k, v in p["rejected"].items() if k not in IMPERSONATION_REASONS)
        out[p["attack"]] = out.get(p["attack"], 0) + n
    return out
