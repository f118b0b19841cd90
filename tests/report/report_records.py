"""Hand-made episode records that are valid ``EpisodeRecord``s, with the counts the session would write."""

from __future__ import annotations

from typing import Any


def step(text: str, ok: bool = True, msg: str = "", kind: str | None = None, **extra: Any) -> dict[str, Any]:
    """A step record without its index (``record`` numbers the steps); ``done`` by the substring rule,
    an empty text is invalid."""
    if kind is None:
        kind = "done" if "done" in text else "invalid" if not text.strip() else "executed"
    fb = "" if kind == "done" else ("success " if ok and kind != "invalid" else f"failed because {msg}")
    return {
        "step": text,
        "kind": kind,
        "success": ok and kind != "invalid",
        "message": msg,
        "feedback": fb,
        **extra,
    }


def record(steps: list[dict[str, Any] | str], success: bool = False, **kw: Any) -> dict[str, Any]:
    """An episode record (a decoded JSON line): the steps numbered, L, n_outputs and n_invalid counted
    from them, and an end reason that fits them unless given."""
    steps = [step(s) if isinstance(s, str) else s for s in steps]
    steps = [{**s, "index": i, "counted": s["kind"] != "done"} for i, s in enumerate(steps)]
    if steps and steps[-1]["kind"] == "done":
        end = "done"
    elif len(steps) >= 25:
        end = "step_limit"
    else:
        end = "error" if kw.get("error") else "interrupted"
    return {
        "episode_id": kw.pop("episode_id", "e"),
        "split": "seen",
        "task_type": kw.pop("task_type", "pick_and_place_simple"),
        "type_label": kw.pop("type_label", ""),
        "success": success,
        "steps": steps,
        "n_outputs": len(steps),
        "L": sum(s["counted"] for s in steps),
        "n_invalid": sum(s["kind"] == "invalid" for s in steps),
        "expert_length": kw.pop("expert_length", 4),
        "end_reason": kw.pop("end_reason", end),
        "error": None,
        **kw,
    }
