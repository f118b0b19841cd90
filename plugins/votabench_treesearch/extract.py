"""Training rows from a successful path (paper appendix "Data Sample").

For each step of the path: one SFT row (the SFT prompt at the node, the chosen response), one action
pair per rejected sibling (same prompt; chosen vs sibling response), and one state pair per distinct
state a sibling leads to (prompt: the current state and the chosen step; chosen: the description of the
state the chosen step leads to; rejected: the one the sibling leads to). State texts are the backend's
own ``describe()``. Rows are built with the trainer's format helpers, so the trainer reads exactly this.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

from votabench import answer
from votabench.policies.recipe import Recipe
from votabench.runs.training_data import action_pair, sft_row, state_pair, user_turn
from votabench.world.png import encode_png
from votabench_treesearch.config import SearchConfig
from votabench_treesearch.tree import Candidate, Node, PathStep, SearchResult, normalize_step


@dataclass
class EpisodeRows:
    """Everything one episode contributes: rows, and the image files they name (PNG bytes)."""

    sft: list[dict[str, Any]] = field(default_factory=list)
    action: list[dict[str, Any]] = field(default_factory=list)
    state: list[dict[str, Any]] = field(default_factory=list)
    images: dict[str, bytes] = field(default_factory=dict)  # relative path -> PNG


def reasoning_of(cand: Candidate) -> str:
    """The reasoning of the candidate's raw answer, as the parser reads it, on one line ("" if none)."""
    return " ".join((answer.reasoning_of(cand.raw) or "").split())


def response_text(cand: Candidate, reasoning: bool = True) -> str | None:
    """The candidate as a Reasoning/Action/Object answer whose Action/Object are the step it executed.

    Rebuilt from the step (not the raw text), so the row never disagrees with what was executed; an
    unparsable output keeps its raw text (a useful rejected answer); None when there is nothing to show.
    ``reasoning=False`` (a prompt that asks for no reasoning line): ``Action:`` / ``Object:`` only.
    """
    if cand.step.strip():
        return answer.format(cand.step, reasoning_of(cand) if reasoning else None)
    raw = (cand.raw or "").strip()
    return raw or None


ROW_PROMPT_MODE = "sft"  # the planner prompt of every row


def rows_recipe(observation: str) -> Recipe:
    """The recipe of the rows built here (the collector records it beside them): the built-in ``sft``
    template of the observation's world, as :func:`sft_prompt` fills it."""
    return Recipe.builtin(ROW_PROMPT_MODE, observation)


def sft_prompt(node: Node, episode: Any) -> str:
    """The SFT-mode planner prompt at ``node``: exactly what an SFT-mode policy is shown there.

    With ``observation="image"`` the state reaches the model as the node's image, as in the paper;
    with ``text`` (or ``both``) the text-world template shows the observation text instead (the same
    choice :class:`~votabench.policies.prompts.PromptBuilder` makes for a policy).
    """
    from votabench.policies.prompts import build_prompt

    obs = node.observation
    return build_prompt(
        ROW_PROMPT_MODE,
        obs.instruction or episode.instruction,
        list(node.history),
        list(obs.object_words),
        visible=obs.visible_text,
    )


def sft_reasoning(node: Node) -> bool:
    """Whether the SFT template at ``node`` asks for a reasoning line (the text-world one does not)."""
    from votabench.policies.prompts import builtin_template, wants_reasoning

    return wants_reasoning(
        builtin_template(ROW_PROMPT_MODE, "text" if node.observation.visible_text is not None else "image")
    )


def state_prompt(node: Node, step: str) -> str:
    """The state-prediction prompt: the chosen step and, in the text world, the current state's text."""
    from votabench.policies.prompts import build_state_prompt

    text = node.observation.visible_text
    return build_state_prompt(step, node.state_text if text is not None else None)


def state_answer(current: str, nxt: str) -> str:
    return f"Current State: {current}\nNext State: {nxt}"


def _rejected_actions(ps: PathStep, cfg: SearchConfig) -> list[Candidate]:
    chosen_key = normalize_step(ps.chosen.step)
    out = []
    for c in ps.siblings:
        if normalize_step(c.step) == chosen_key:
            continue  # never a pair of the same step (possible only with merging off)
        if cfg.rejected_from == "below-tau" and c.r_total_bounds(cfg)[1] >= cfg.tau:
            continue  # a sibling the search itself found good enough to expand is no negative
        out.append(c)
    return out


def episode_key(episode_id: str) -> str:
    """A file-name-safe episode key (``#`` is awkward in paths and URLs)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", episode_id)


def build_rows(result: SearchResult, cfg: SearchConfig, judge_name: str, policy_name: str) -> EpisodeRows:
    """The rows of a successful search; an empty EpisodeRows for a failed one."""
    rows = EpisodeRows()
    if not result.success:
        return rows
    ep = result.episode
    common = {"task_type": ep.task_type, "split": ep.split, "policy": policy_name, "judge": judge_name}
    for t, ps in enumerate(result.path):
        node, chosen = ps.node, ps.chosen
        images: list[str] = []
        img = node.observation.image
        if img is not None and cfg.save_images:
            rel = f"images/{episode_key(ep.id)}/node{node.id:04d}.png"
            rows.images[rel] = encode_png(img)
            images = [rel]
        prompt = user_turn(sft_prompt(node, ep), n_images=len(images))
        reasoning = sft_reasoning(node)
        chosen_text = response_text(chosen, reasoning)
        assert chosen_text is not None  # a path step executed, so it has a step text
        meta = {**common, "node": node.id, "chosen_step": chosen.step, "chosen_score": chosen.r_total}
        rows.sft.append(sft_row(ep.id, t, prompt, chosen_text, images=images, **common, node=node.id))

        seen_answers = {chosen_text}
        for c in _rejected_actions(ps, cfg):
            text = response_text(c, reasoning)
            if text is None or text in seen_answers:
                continue
            seen_answers.add(text)
            rows.action.append(
                action_pair(
                    ep.id,
                    t,
                    prompt,
                    chosen_text,
                    text,
                    images=images,
                    **meta,
                    rejected_step=c.step,
                    rejected_score=c.r_total,
                    rejected_executed=c.executed,
                )
            )

        if chosen.done or chosen.state_text is None:
            continue  # `done` leads to no new state: it ends the episode
        sprompt = user_turn(state_prompt(node, chosen.step), n_images=len(images))
        good = state_answer(node.state_text, chosen.state_text)
        seen_states = {chosen.state_text}
        for c in _rejected_actions(ps, cfg):
            if c.done or c.state_text is None or c.state_text in seen_states:
                continue
            seen_states.add(c.state_text)
            rows.state.append(
                state_pair(
                    ep.id,
                    t,
                    sprompt,
                    good,
                    state_answer(node.state_text, c.state_text),
                    images=images,
                    **meta,
                    rejected_step=c.step,
                    rejected_executed=c.executed,
                )
            )
    return rows
