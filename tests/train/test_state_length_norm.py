"""``state_length_norm``: the state term on per-token log-probs, against the unnormalised loss: hand-computed
values, equality where every state answer is one token, λ = 0 is DPO either way, a real training step."""

from __future__ import annotations

import json
import math

import pytest
import torch
from votabench_d2po.api import build_trainer, train
from votabench_d2po.config import DPOConfig, preset
from votabench_d2po.loss import dpo_loss, forward_logps, per_token_for_state, preference_loss
from votabench_d2po.options import ConfigError

from votabench.cli.failures import run_app
from votabench.cli.main import app

FAST = dict(batch_size=4, micro_batch_size=4, show_progress=False, warmup_ratio=0.0)


def _softplus(x: float) -> float:  # −log σ(−x)
    return math.log1p(math.exp(x))


# pairs: (action, state); sequences [chosen_a, chosen_s, rejected_a, rejected_s]
LOGPS = torch.tensor([-2.0, -6.0, -3.0, -12.0], dtype=torch.float64)
REF = torch.tensor([-2.5, -8.0, -2.5, -10.0], dtype=torch.float64)
TOKENS = torch.tensor([2, 3, 2, 4])
KIND = torch.tensor([0, 1])


def test_hand_computed_values_with_and_without_the_norm() -> None:
    beta = 0.5
    # action margin: β((−2 + 2.5) − (−3 + 2.5)) = 0.5, summed either way
    action = _softplus(-0.5)
    # state margin summed: β((−6 + 8) − (−12 + 10)) = 2; per token: β((−6 + 8)/3 − (−12 + 10)/4) = 7/12
    state_sum, state_mean = _softplus(-2.0), _softplus(-7 / 12)
    for lam in (1.0, 2.0):
        plain, _ = preference_loss(LOGPS, REF, TOKENS, KIND, beta=beta, lam=lam, mode="balanced")
        normed, stats = preference_loss(
            LOGPS, REF, TOKENS, KIND, beta=beta, lam=lam, mode="balanced", state_length_norm=True
        )
        assert plain.item() == pytest.approx(action + lam * state_sum, abs=1e-12)
        assert normed.item() == pytest.approx(action + lam * state_mean, abs=1e-12)
    assert stats["logps/chosen"].tolist() == [-2.0, -2.0] and stats["logps/rejected"].tolist() == [-3.0, -3.0]
    mixed, _ = preference_loss(
        LOGPS, REF, TOKENS, KIND, beta=beta, lam=3.0, mode="mixed", state_length_norm=True
    )
    assert mixed.item() == pytest.approx((action + 3.0 * state_mean) / 2, abs=1e-12)
    # each answer by its own length, the action pairs' sums left alone
    assert per_token_for_state(LOGPS, TOKENS, KIND).tolist() == [-2.0, -2.0, -3.0, -3.0]


def test_equal_to_the_unnormalised_loss_when_every_state_answer_is_one_token() -> None:
    g = torch.Generator().manual_seed(0)
    kind = torch.tensor([0, 1, 0, 1, 1])
    logps = -10 * torch.rand(10, generator=g, dtype=torch.float64)
    ref = -10 * torch.rand(10, generator=g, dtype=torch.float64)
    tokens = torch.where(kind.repeat(2) == 1, 1, torch.randint(2, 9, (10,), generator=g))
    for mode in ("balanced", "mixed"):
        a, _ = preference_loss(logps, ref, tokens, kind, beta=0.1, lam=1.0, mode=mode)
        b, _ = preference_loss(logps, ref, tokens, kind, beta=0.1, lam=1.0, mode=mode, state_length_norm=True)
        assert a.item() == b.item()
    longer = tokens.clone()
    longer[1] = 5  # one state answer of 5 tokens: the two differ
    a, _ = preference_loss(logps, ref, longer, kind, beta=0.1, lam=1.0, mode="balanced")
    b, _ = preference_loss(
        logps, ref, longer, kind, beta=0.1, lam=1.0, mode="balanced", state_length_norm=True
    )
    assert a.item() != pytest.approx(b.item(), abs=1e-6)


def test_it_needs_state_pairs() -> None:
    DPOConfig(state_length_norm=True)  # d2po: both kinds
    with pytest.raises(
        ConfigError, match="state_length_norm normalises the state term; it needs state pairs"
    ):
        DPOConfig(kinds=("action",), lam=0.0, state_length_norm=True)


@pytest.fixture(scope="module")
def normed(tiny_text, text_data, tmp_path_factory):
    """A D²PO trainer with the flag, its policy moved away from its (live, frozen) reference."""
    cfg = DPOConfig(max_steps=1, model_dtype="float64", state_length_norm=True, **FAST)
    built = build_trainer("d2po", tiny_text, text_data, tmp_path_factory.mktemp("normed"), cfg)
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in built.trainer.model.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return built


def _batch(built, kinds: tuple[int, ...]) -> dict:
    pool = {k: [e for e in built.examples if e.kind == k] for k in (0, 1)}
    return built.trainer.data_collator([pool[k].pop(0) for k in kinds])


def _loss_and_grads(trainer, batch) -> tuple[float, list[torch.Tensor]]:
    trainer.model.train()
    trainer.model.zero_grad()
    loss = trainer.compute_loss(trainer.model, batch)
    loss.backward()
    return loss.item(), [p.grad.clone() for p in trainer.model.parameters()]


def test_the_trainer_s_state_term_is_dpo_on_per_token_log_probs(normed) -> None:
    tr = normed.trainer
    batch = _batch(normed, (0, 0, 1, 1))
    tr.model.train()
    with torch.no_grad():
        ours = tr.compute_loss(tr.model, batch).item()
        logps, n = forward_logps(tr.model, batch)
        ref, _ = forward_logps(tr.ref_model, batch)
    pc, pr, rc, rr = *logps.chunk(2), *ref.chunk(2)
    nc, nr = n.chunk(2)
    assert (nc[2:] > 1).all() and (nr[2:] > 1).all()  # state answers of several tokens
    action, _ = dpo_loss(pc[:2], pr[:2], rc[:2], rr[:2], tr.config.beta)
    state, _ = dpo_loss(pc[2:] / nc[2:], pr[2:] / nr[2:], rc[2:] / nc[2:], rr[2:] / nr[2:], tr.config.beta)
    assert ours == pytest.approx((action + state).item(), abs=1e-12)
    tr.config.state_length_norm = False
    try:
        plain = tr.compute_loss(tr.model, batch).item()
    finally:
        tr.config.state_length_norm = True
    assert plain != pytest.approx(ours, abs=1e-6)


def test_lambda_zero_is_dpo_with_or_without_the_norm(normed) -> None:
    tr = normed.trainer
    mixed, action_only = _batch(normed, (0, 0, 1, 1)), _batch(normed, (0, 0))
    tr.config.lam = 0.0
    try:
        dpo, g_dpo = _loss_and_grads(tr, action_only)
        for flag in (True, False):
            tr.config.state_length_norm = flag
            loss, grads = _loss_and_grads(tr, mixed)
            assert loss == pytest.approx(dpo, abs=1e-12)
            assert max((a - b).abs().max().item() for a, b in zip(grads, g_dpo, strict=True)) < 1e-12
    finally:
        tr.config.lam, tr.config.state_length_norm = 1.0, True
    assert dpo != pytest.approx(math.log(2), abs=1e-4)  # the policy really moved


def test_a_training_run_with_the_flag_trains_and_records_it(tiny_text, text_data, tmp_path) -> None:
    cfg = preset("d2po").replace(learning_rate=2e-3, max_steps=3, state_length_norm=True, **FAST)
    res = train("d2po", tiny_text, text_data, tmp_path / "run", cfg)
    losses = [h["loss"] for h in res.log_history if "loss" in h]
    assert len(losses) == 3 and losses[0] == pytest.approx(2 * math.log(2), abs=1e-5)  # policy = reference
    assert losses[-1] < losses[0] and all(math.isfinite(v) for v in losses)
    run = json.loads((tmp_path / "run" / "votabench_train.json").read_text())
    assert run["config"]["options"]["state_length_norm"] is True


def test_the_command_takes_the_flag_for_d2po_only(tiny_text, text_data, tmp_path, capsys) -> None:
    base = [
        "--model",
        str(tiny_text),
        "--data",
        str(text_data),
        "--out",
        str(tmp_path / "x"),
        "--no-progress",
    ]
    for method, says in (("dpo", "--state-length-norm are for d2po"), ("sft", "state_length_norm apply to")):
        assert run_app(app, ["train", method, *base, "--state-length-norm"]) != 0
        assert says in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    out = tmp_path / "d2po"
    argv = ["train", "d2po", *base[:4], "--out", str(out), "--no-progress", "--state-length-norm"]
    argv += ["--max-steps", "1", "--batch-size", "4", "--micro-batch-size", "4"]
    assert run_app(app, argv) == 0
    options = json.loads((out / "votabench_train.json").read_text())["config"]["options"]
    assert options["state_length_norm"] is True
