"""Trajectory strips: the recorded steps re-executed on the symbolic backend (same episode, seed and
rules) through :func:`votabench.loop.replay.replay`, one rendered frame per planner output."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

from votabench.errors import VotabenchError
from votabench.report.run import settings_of
from votabench.runs.records import EpisodeRecord
from votabench.scoring import metrics

if TYPE_CHECKING:
    from PIL.Image import Image

Frame = tuple["Image", str, str, bool]  # image, the step shown, its recorded feedback, re-execution agreed


def replay_frames(
    record: EpisodeRecord, manifest: dict[str, Any], size: tuple[int, int] = (256, 256)
) -> list[Frame]:
    """Re-execute the recorded steps on the symbolic backend through the session; one rendered frame per
    planner output (the start included), with the step text, its recorded feedback and whether
    re-execution agreed with the record."""
    from votabench.backends.symbolic import SymbolicBackend
    from votabench.data import get_episode
    from votabench.loop.replay import output_of, replay
    from votabench.world.render import draw_view, render_observation, view_of

    settings = settings_of(manifest)
    episode = get_episode(record.episode_id, record.split or settings.get("split"))
    backend = SymbolicBackend(rules=settings.get("rules", "reference"), observation="none")
    frames: list[Frame] = []

    def captions(step: Any) -> tuple[str, str]:
        text = metrics.step_text(step)
        feedback = step.feedback
        if metrics.is_invalid_step(step):
            feedback = "invalid output" + (
                f" (stale feedback: {feedback.strip()})" if feedback.strip() else ""
            )
        return (text if text.strip() else "(invalid output)"), feedback

    def at_reset(session: Any) -> None:
        frames.append((render_observation(backend.state, None, size=size, step_index=0), "start", "", True))

    def after(session: Any, stepped: Any) -> None:
        i = stepped.record.index
        step = record.steps[i]
        shown, feedback = captions(step)
        if metrics.is_done_step(step):  # never executed: a neutral banner, not the last result
            view = dataclasses.replace(view_of(backend.state, "done", i + 1), last_success=None)
            frames.append((draw_view(view, size), "done", feedback, True))
            return
        agreed = step.success == stepped.record.success or metrics.is_invalid_step(step)
        frames.append(
            (render_observation(backend.state, shown, size=size, step_index=i + 1), shown, feedback, agreed)
        )

    end = record.end_reason if record.end_reason in ("error", "timeout") else None
    rec = replay(
        backend,
        episode,
        [output_of(s) for s in record.steps],
        rules=backend.rules,
        seed=record.seed,
        end=end,
        on_reset=at_reset,
        on_step=after,
        strict=False,
    )
    for step in record.steps[len(rec.steps) :]:  # the replay ended before the record did
        shown, feedback = captions(step)
        img = render_observation(backend.state, shown, size=size, step_index=step.index + 1)
        frames.append(
            (img, shown, f"not re-executed (the replay ended: {rec.end_reason}); {feedback}", False)
        )
    return frames


def trajectory_strip(
    record: EpisodeRecord, manifest: dict[str, Any], path: Path, per_row: int = 6
) -> tuple[Path, int]:
    """A grid of the frames with each step's feedback under it; returns the path and how many
    re-executed steps disagreed with the record (0 for a faithful replay)."""
    from PIL import Image, ImageDraw

    from votabench.world.render import default_font, fit_text

    frames = replay_frames(record, manifest)
    fw, fh = frames[0][0].size
    cap_h, head_h, gap = 34, 44, 6
    rows = -(-len(frames) // per_row)
    cols = min(per_row, len(frames))
    width = cols * fw + (cols + 1) * gap
    sheet = Image.new("RGB", (width, head_h + rows * (fh + cap_h + gap) + gap), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    f_head, f_cap = default_font(15), default_font(11)
    ok = record.success
    head = f"{record.episode_id}  [{record.type_label}]  {'SUCCESS' if ok else 'FAILED'}"
    draw.text(
        (gap, 4),
        fit_text(draw, head, f_head, width - 2 * gap),
        fill=(30, 120, 40) if ok else (190, 40, 40),
        font=f_head,
    )
    instr = instruction(record)
    if instr:
        draw.text(
            (gap, 24), fit_text(draw, "goal: " + instr, f_cap, width - 2 * gap), fill=(70, 70, 70), font=f_cap
        )
    disagreements = 0
    for k, (img, _shown, feedback, agreed) in enumerate(frames):
        r, c = divmod(k, per_row)
        x = gap + c * (fw + gap)
        y = head_h + r * (fh + cap_h + gap)
        sheet.paste(img, (x, y))
        colour = (
            (120, 120, 120)
            if not feedback
            else (40, 120, 50)
            if feedback.startswith("success")
            else (190, 40, 40)
        )
        cap = feedback.strip() or ("" if k == 0 else "(no feedback)")
        if not agreed:
            disagreements += 1
            cap = "(re-execution differs) recorded: " + cap
            colour = (200, 120, 0)
        for j, line in enumerate(_wrap(draw, cap, f_cap, fw, 2)):
            draw.text((x, y + fh + 3 + j * 14), line, fill=colour, font=f_cap)
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)
    return path, disagreements


def _wrap(draw: Any, text: str, font: Any, width: int, max_lines: int) -> list[str]:
    from votabench.world.render import fit_text

    words, lines, cur = text.split(), [], ""
    for w in words:
        trial = f"{cur} {w}".strip()
        if draw.textlength(trial, font=font) <= width or not cur:
            cur = trial
        else:
            lines.append(cur)
            cur = w
    if cur:
        lines.append(cur)
    if len(lines) > max_lines:
        lines = [*lines[: max_lines - 1], fit_text(draw, " ".join(lines[max_lines - 1 :]), font, width)]
    return lines


def instruction(record: EpisodeRecord) -> str:
    """The episode's instruction: from the record if it has one, else from the episode data."""
    if getattr(record, "instruction", None):
        return str(record.instruction)  # type: ignore[attr-defined]  # an extra field some producers add
    try:
        from votabench.data import get_episode

        return get_episode(record.episode_id, record.split).instruction
    except (VotabenchError, KeyError, ValueError):
        return ""
