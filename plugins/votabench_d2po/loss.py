"""Sequence log-probabilities and the sigmoid DPO / D²PO loss.

DPO (Rafailov et al.) per pair, with r(y) = β·(log π_θ(y|x) − log π_ref(y|x)):

    ℓ = −log σ(r(y_w) − r(y_l))

D²PO (the paper's §3.3) sums the action-selection and state-prediction terms: L = L_action + λ·L_state.
Here each pair carries a weight and the loss is Σ_i w_i ℓ_i; :func:`pair_weights` sets w_i so the sum is
exactly "action mean + λ × state mean" (balanced batches) or "mean over the batch, state pairs × λ"
(mixed batches).

With ``state_length_norm`` (:func:`preference_loss`), a state pair's log π(y|x) of each answer, policy and
reference, is its sum divided by the answer's token count |y|: r(y) = β·(log π_θ(y|x) − log π_ref(y|x))/|y|
for the state term, the action term's sums unchanged.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

NON_MODEL_KEYS = ("completion_ids", "completion_mask", "kind", "index", "ref_logps")


def model_inputs(batch: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in batch.items() if k not in NON_MODEL_KEYS}


def token_logps(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """log p(target) per position, one sequence at a time to bound the float32 [K × vocab] temporaries."""
    out = []
    for lg, tg in zip(logits, targets, strict=True):
        if lg.dtype in (torch.float16, torch.bfloat16):
            lg = lg.float()
        out.append(lg.gather(-1, tg.unsqueeze(-1)).squeeze(-1) - torch.logsumexp(lg, dim=-1))
    return torch.stack(out)


def forward_logps(model: Any, batch: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
    """(summed answer log-prob per sequence [N], answer token count [N]) from one forward."""
    k = batch["completion_ids"].shape[1]
    out = model(**model_inputs(batch), use_cache=False, logits_to_keep=k + 1)
    logits = out.logits[:, -(k + 1) : -1]  # position t predicts token t+1
    lp = token_logps(logits, batch["completion_ids"])
    mask = batch["completion_mask"].to(lp.dtype)
    return (lp * mask).sum(-1), mask.sum(-1)


def pair_weights(kind: torch.Tensor, lam: float, mode: str) -> torch.Tensor:
    """Per-pair weights w with Σ w ℓ = L_action + λ·L_state (balanced) or mean with state × λ (mixed)."""
    is_state = kind == 1
    w = torch.zeros(kind.shape, dtype=torch.float64, device=kind.device)  # cast to the loss dtype later
    if mode == "balanced":
        n_s = int(is_state.sum())
        n_a = kind.numel() - n_s
        if n_a:
            w[~is_state] = 1.0 / n_a
        if n_s:
            w[is_state] = lam / n_s
    elif mode == "mixed":
        w[~is_state] = 1.0 / kind.numel()
        w[is_state] = lam / kind.numel()
    else:
        raise ValueError(f"unknown loss mode {mode!r}")
    return w


def dpo_loss(
    policy_chosen: torch.Tensor,
    policy_rejected: torch.Tensor,
    ref_chosen: torch.Tensor,
    ref_rejected: torch.Tensor,
    beta: float,
    weights: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted sigmoid DPO loss (plain mean without ``weights``) and per-pair statistics (detached)."""
    chosen_rewards = beta * (policy_chosen - ref_chosen)
    rejected_rewards = beta * (policy_rejected - ref_rejected)
    losses = -F.logsigmoid(chosen_rewards - rejected_rewards)
    loss = losses.mean() if weights is None else (losses * weights.to(losses.dtype)).sum()
    stats = {
        "losses": losses.detach(),
        "rewards/chosen": chosen_rewards.detach(),
        "rewards/rejected": rejected_rewards.detach(),
        "rewards/margins": (chosen_rewards - rejected_rewards).detach(),
        "rewards/accuracies": (chosen_rewards > rejected_rewards).float().detach(),
        "logps/chosen": policy_chosen.detach(),
        "logps/rejected": policy_rejected.detach(),
    }
    return loss, stats


def per_token_for_state(logps: torch.Tensor, n_tokens: torch.Tensor, kind: torch.Tensor) -> torch.Tensor:
    """Summed log-probs of a batch's [chosen; rejected] sequences ([2N]) with each state pair's two
    answers divided by their own token counts; the action pairs' stay sums (``kind`` is per pair, [N])."""
    is_state = (kind == 1).repeat(2)
    return torch.where(is_state, logps / n_tokens.to(logps.dtype).clamp(min=1), logps)


def preference_loss(
    logps: torch.Tensor,
    ref_logps: torch.Tensor,
    n_tokens: torch.Tensor,
    kind: torch.Tensor,
    *,
    beta: float,
    lam: float,
    mode: str,
    state_length_norm: bool = False,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L_action + λ·L_state (:func:`pair_weights`) from one forward's summed answer log-probs over the
    batch's [chosen; rejected] sequences, policy and reference, and the answers' token counts."""
    if state_length_norm:
        logps = per_token_for_state(logps, n_tokens, kind)
        ref_logps = per_token_for_state(ref_logps, n_tokens, kind)
    pc, pr = logps.chunk(2)
    rc, rr = ref_logps.chunk(2)
    return dpo_loss(pc, pr, rc, rr, beta, pair_weights(kind, lam, mode))
