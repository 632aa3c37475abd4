"""The end of a run: ``out/metrics.json`` and the one line ``blockrl-train`` closes with."""
from __future__ import annotations

NAME = "[blockrl-train]"


def finish(run, status: str, error: str | None = None) -> dict:
    """Write ``out/metrics.json`` (status, counters, best and final evaluation, the machine the minutes are from)."""
    from blockrl.encoders.transform import encoder_kind
    from blockrl.utils.io import write_metrics
    from blockrl.utils.machine import machine_info

    s = run.state
    m = {"status": status, "frames": s["frames"], "episodes": s["episodes"], "updates": s["updates"],
         "minutes": s["elapsed_s"] / 60, "best_eval_success": s["best_success"], "final_eval": s["last_eval"],
         "num_objects": run.task.num_objects, "horizon": run.task.horizon,
         "policy": getattr(run.policy_factory, "name", "?"), "encoder": encoder_kind(run.encoder),
         "replay_bytes_per_transition": run.buffer.bytes_per_transition(), "machine": machine_info()}
    if error:
        m["error"] = error
    write_metrics(run.out, m)
    return m


def closing_line(out, m: dict) -> str:
    last = (m.get("final_eval") or {}).get("success_rate")
    success = "no evaluation" if last is None else f"eval success {last:.3f} (best {m['best_eval_success']:.3f})"
    updates = "" if m["updates"] else "; no update was made (the run ended within warm-up)"
    return f"{NAME} {m['status']}: {m['frames']} frames, {m['updates']} updates, {success}{updates} -> {out}"
