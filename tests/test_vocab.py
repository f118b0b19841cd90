"""One home for each rule of the vocabulary (issue 12.1): every reader uses votabench.vocab's objects, and
no module of the package or the plugins writes its own copy."""

from __future__ import annotations

import hashlib
import random
import re
from pathlib import Path

import pytest

from votabench import vocab
from votabench.registry import Registry, RegistryError
from votabench.world.rules import Rules

ROOT = Path(__file__).resolve().parents[1]


def test_prompts_parsing_analysis_simulator_and_plugins_share_one_skill_list():
    from votabench_thor import skills as thor_skills
    from votabench_treesearch import builtin as ts_builtin

    from votabench import answer
    from votabench.policies import builtin, prompts
    from votabench.scoring import analysis
    from votabench.world import skills

    assert skills.SKILLS is vocab.SKILLS  # the simulator's dispatch
    assert thor_skills.SKILLS is vocab.SKILLS  # the AI2-THOR plugin's dispatch
    assert analysis.SKILLS is vocab.SKILLS  # error analysis
    assert builtin.SKILLS is vocab.SKILLS  # the random policy
    assert prompts.ACTIONS is vocab.ACTION_LIST  # the prompt's Action List
    assert frozenset(vocab.ACTION_LIST) == answer._VALID_ACTIONS  # what the response parser accepts
    assert ts_builtin.ACTIONS is vocab.PROMPT_SKILLS  # the tree-search sampler
    # The two orders are the reference's two orders of the same eight words.
    assert sorted(vocab.PROMPT_SKILLS) == sorted(vocab.SKILLS) and len(set(vocab.SKILLS)) == 8
    assert (*vocab.PROMPT_SKILLS, vocab.DONE) == vocab.ACTION_LIST
    assert vocab.SKILLS == ("find", "pick up", "put down", "open", "close", "turn on", "turn off", "slice")
    assert vocab.PROMPT_SKILLS.index("slice") == 5  # the prompt shows slice before the toggles


def test_the_output_limit_and_observation_modes_have_one_home():
    from votabench_thor import backend as thor_backend
    from votabench_treesearch import config as ts_config

    from votabench.backends import symbolic
    from votabench.data import build
    from votabench.leaderboard import submission
    from votabench.loop import env, fidelity, session
    from votabench.scoring import analysis

    for module in (session, analysis, fidelity, build):
        assert module.MAX_OUTPUTS is vocab.MAX_OUTPUTS == 25, module.__name__
    assert submission.MAX_OUTPUTS_PER_EPISODE == vocab.MAX_OUTPUTS
    assert session.EpisodeSession.__dataclass_fields__["max_outputs"].default == vocab.MAX_OUTPUTS
    for module in (env, symbolic, thor_backend):
        assert module.OBSERVATION_MODES is vocab.OBSERVATION_MODES, module.__name__
    assert vocab.OBSERVATION_MODES == ("text", "image", "both", "none")
    assert ts_config.Observation is vocab.ObservationMode


def test_the_default_observation_and_prompt_modes_have_one_home():
    import inspect

    from votabench_openai.policy import OpenAIPolicy
    from votabench_treesearch.config import SearchConfig
    from votabench_treesearch.search import Parts

    from votabench.backends.symbolic import SymbolicBackend
    from votabench.loop.env import VoTaBenchEnv
    from votabench.policies.prompts import PromptBuilder
    from votabench.policies.recorded import apply_recorded_defaults
    from votabench.runs.runspec import RunConfig

    assert vocab.DEFAULT_OBSERVATION == "text" and vocab.DEFAULT_PROMPT_MODE == "icl"
    for fn in (SymbolicBackend, VoTaBenchEnv):
        assert inspect.signature(fn).parameters["observation"].default is vocab.DEFAULT_OBSERVATION
    assert SearchConfig().observation is vocab.DEFAULT_OBSERVATION
    assert Parts.__dataclass_fields__["observation"].default is vocab.DEFAULT_OBSERVATION
    assert RunConfig.__dataclass_fields__["observation"].default is vocab.DEFAULT_OBSERVATION
    assert apply_recorded_defaults("random", {}, None)[1] is vocab.DEFAULT_OBSERVATION
    for fn in (PromptBuilder, OpenAIPolicy):
        assert inspect.signature(fn).parameters["prompt_mode" if fn is OpenAIPolicy else "mode"].default is (
            vocab.DEFAULT_PROMPT_MODE
        )
    assert PromptBuilder().mode == vocab.DEFAULT_PROMPT_MODE


def _sources() -> list[Path]:
    files = [*(ROOT / "votabench").rglob("*.py"), *(ROOT / "plugins").rglob("*.py")]
    return [p for p in files if p != ROOT / "votabench" / "vocab.py"]


# Copies of the vocabulary as source text: a skill sequence, a limit constant, the mode tuple, the words
# of a boolean parser, a sha256 seed helper.
_COPIES = {
    "skill list": re.compile(r"""["']find["']\s*,\s*["']pick up["']\s*,\s*["']put down["']"""),
    "output limit": re.compile(r"^\s*[A-Z_]*(?:MAX|STEPS|OUTPUTS)[A-Z_]*\s*(?::[^=]*)?=\s*25\b", re.M),
    "observation modes": re.compile(r"""["']text["']\s*,\s*["']image["']\s*,\s*["']both["']"""),
    "boolean words": re.compile(r"""["']true["']\s*,\s*["']yes["']|["']1["']\s*,\s*["']true["']"""),
    "seed hash": re.compile(r"int\.from_bytes\(\s*digest"),
    # A default observation or prompt mode written as a literal (a declaration or a signature's default;
    # a call's explicit argument, ``observation="text"``, is no copy).
    "default modes": re.compile(
        r"""(?i:observation|prompt_mode)\w*(?:\s*:[^\n]*)?\s+=\s*["'](?:text|icl)["']\s*(?:[,)#]|$)""", re.M
    ),
}


_PENDING: dict[str, list[str]] = {}


@pytest.mark.parametrize("what", sorted(_COPIES))
def test_no_module_writes_its_own_copy(what):
    pattern = _COPIES[what]
    found = [p.relative_to(ROOT).as_posix() for p in _sources() if pattern.search(p.read_text("utf-8"))]
    assert sorted(found) == _PENDING.get(what, []), f"{what} written outside votabench/vocab.py: {found}"
    assert pattern.search((ROOT / "votabench" / "vocab.py").read_text("utf-8"))  # the pattern is live


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        *[(True, True), (False, False), ("1", True), ("0", False), ("TRUE", True), (" yes ", True)],
        *[("no", False), ("On", True), ("off", False), (1, True), (0, False)],
    ],
)
def test_parse_bool_accepts_the_option_spellings(value, expected):
    assert vocab.parse_bool(value) is expected


@pytest.mark.parametrize("value", ["maybe", "", "2", None, 2.5])
def test_parse_bool_refuses_anything_else_naming_the_accepted_words(value):
    with pytest.raises(ValueError, match="true/false"):
        vocab.parse_bool(value)


def test_the_parsers_that_read_booleans_agree():
    from votabench_hf.policy import _coerce
    from votabench_openai.client import OpenAIConfigError, RequestSettings, check

    from votabench.errors import VotabenchError

    assert Rules.resolve("reference:slice_requires_knife=yes").slice_requires_knife is True
    assert Rules.resolve("strict:slice_requires_knife=off").slice_requires_knife is False
    with pytest.raises(ValueError, match=r"rule slice_requires_knife='maybe' must be true or false"):
        Rules.resolve("reference:slice_requires_knife=maybe")
    for value in ("yes", " on", "1", True):
        assert _coerce("send_image", value, bool) is True
        assert check(RequestSettings, send_image=value).send_image is True
    # "maybe" was True for the hf policy (bool("maybe")); now every parser refuses it.
    with pytest.raises(VotabenchError, match="send_image must be bool"):
        _coerce("send_image", "maybe", bool)
    with pytest.raises(OpenAIConfigError, match="send_image must be true or false, got 'maybe'"):
        check(RequestSettings, send_image="maybe")


def _old_seed(parts: tuple[object, ...], sep: str, order: str) -> int:
    digest = hashlib.sha256(sep.join(map(str, parts)).encode()).digest()
    return int.from_bytes(digest[:8], order)  # type: ignore[arg-type]


def test_the_seed_helpers_draw_what_they_drew_before():
    from votabench_treesearch.builtin import _stable_rng

    from votabench.world.layout import stable_rng as layout_rng

    parts = ("valid_seen/42", 3)
    assert vocab.seed_hash(*parts) == _old_seed(parts, "\x1f", "little")  # random policy, ICL order
    assert layout_rng(*parts).random() == random.Random(_old_seed(parts, ":", "big")).random()
    assert _stable_rng(*parts).random() == random.Random(_old_seed(parts, "\x1f", "big")).random()
    assert 0 <= vocab.seed_hash("x") < 2**64


def test_one_option_rule_for_every_factory():
    def takes_two(seed: int = 0, noise: float = 0.0) -> None: ...

    def takes_any(seed: int = 0, **kwargs: object) -> None: ...

    reg: Registry = Registry("policy")
    reg.register("two", takes_two)
    reg.register("any", takes_any)
    assert reg.accepts("two", "seed") and not reg.accepts("two", "temperature")
    assert reg.accepts("any", "temperature")
    reg.check_options("two", {"seed": 1})
    reg.check_options("any", {"whatever": 1})
    with pytest.raises(
        RegistryError, match=r"^policy 'two' does not take option\(s\) nosie; it takes: seed, noise$"
    ):
        reg.check_options("two", {"nosie": 1, "seed": 2})


def test_the_step_readers_agree_on_every_skill_of_the_vocabulary():
    """The executor's reference parser, error analysis and the answer writer read each skill of the one
    list the same way, through one splitter (they differ, on purpose, only on text that is not a plain
    skill step)."""
    from votabench import answer
    from votabench.scoring import analysis
    from votabench.world import skills

    for skill in vocab.SKILLS:
        text = f"{skill} apple"
        parsed = skills.parse_step(text)
        assert parsed is not None and parsed.skill == skill and parsed.name == "Apple"
        assert analysis.parse_step(text) == (skill, "Apple")
        assert answer.split_step(text) == (skill, "apple")
        assert answer.action_object(text) == (skill, "apple")
    assert skills.parse_step("dance apple") is None and analysis.parse_step("dance apple")[0] is None
    assert answer.split_step("dance apple") is None
    assert answer.action_object(vocab.DONE) == (vocab.DONE, "none")
