"""``openai`` judge: rates a candidate step 1-5 for goal progress with a chat-completions model.

The prompt (:func:`votabench.policies.prompts.build_judge_prompt`) follows the structure of the paper's
process-reward prompt in our own words: goal, earlier steps, the candidate step, its execution result,
the resulting state (text, plus the rendered image when the request has one), the 1-5 scale with
examples, and the ``Goal Progress Score: [n]`` output line. Scores are extracted as the reference does
(:func:`votabench.policies.parsing.extract_score`); a failed request or an answer without a number gives
``None``. The raw answers of the last ``score`` call are kept in ``last_raw`` for inspection.

Not a privileged judge: it sees what the planner could (the episode's view, the history, the step and
its result), never the episode's upstream plan or the true state (``JudgeRequest.privileged`` is None).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from votabench.policies.base import JudgeRequest
from votabench.policies.cache import open_active
from votabench.policies.parsing import extract_score
from votabench.policies.prompts import JUDGE_PLACEHOLDERS, build_judge_prompt, load_template
from votabench_openai.cached import CachedChat
from votabench_openai.client import (
    DEFAULT_MAX_RESPONSE_BYTES,
    ChatClient,
    RequestSettings,
    check,
    user_message,
)


class OpenAIJudge:
    """Options: model, base_url, temperature (0, as the paper's GPT-4o judge), max_tokens (512),
    concurrency (8), timeout (a total deadline per HTTP attempt), max_retries, api_key_env, template (a
    judge template file), send_image, max_response_bytes (1 MiB: a longer answer is an error).
    """

    name = "openai"

    def __init__(
        self,
        model: str | None = None,
        base_url: str | None = None,
        temperature: float = 0.0,
        max_tokens: int = 512,
        concurrency: int = 8,
        timeout: float = 60.0,
        max_retries: int = 4,
        api_key_env: str = "OPENAI_API_KEY",
        template: str | Path | None = None,
        send_image: bool = True,
        backoff: float = 0.5,
        max_response_bytes: int = DEFAULT_MAX_RESPONSE_BYTES,
    ) -> None:
        self.client = ChatClient(
            base_url,
            model,
            concurrency=concurrency,
            timeout=timeout,
            max_retries=max_retries,
            backoff=backoff,
            api_key_env=api_key_env,
            max_response_bytes=max_response_bytes,
        )
        o = check(RequestSettings, temperature=temperature, max_tokens=max_tokens, send_image=send_image)
        self.temperature, self.max_tokens, self.send_image = o.temperature, o.max_tokens, o.send_image
        self.template = load_template(template, JUDGE_PLACEHOLDERS) if template is not None else None
        self.last_raw: list[str | None] = []
        self.last_errors: list[str | None] = []
        self.calls = CachedChat(self.client, open_active())  # the cache of model calls, when asked for

    def prompt(self, req: JudgeRequest) -> str:
        return build_judge_prompt(
            req.episode.instruction,
            req.history,
            req.step,
            req.feedback,
            req.state_text,
            template=self.template,
            world="image" if (req.image is not None and self.send_image) else "text",
        )

    def score(self, requests: Sequence[JudgeRequest]) -> list[float | None]:
        async def one(req: JudgeRequest) -> tuple[str | None, str | None]:
            msg = user_message(self.prompt(req), req.image if self.send_image else None)
            res = await self.calls.chat([msg], temperature=self.temperature, max_tokens=self.max_tokens)
            return res.content, res.error

        results: list[tuple[str | None, str | None]] = self.client.run([one(r) for r in requests])
        self.last_raw = [c for c, _ in results]
        self.last_errors = [e for _, e in results]
        return [None if err is not None else extract_score(content) for content, err in results]

    def close(self) -> None:
        self.client.close()
        self.calls.close()

    def __repr__(self) -> str:
        return f"OpenAIJudge({self.client!r})"
