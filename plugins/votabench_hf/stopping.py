"""Stop generating once a planner answer is complete: its ``Action:`` and ``Object:`` lines are final.

The parser (:func:`votabench.answer.parse`) reads the *first* ``Action:`` and the first ``Object:``
match, each value running to the end of its line. Once both first matches exist and are followed by a
newline, no further text can change them (:func:`votabench.answer.is_complete`), so stopping there gives
exactly the step that generating to ``max_tokens`` would give (only the recorded raw text is shorter). An
answer that never completes its fields runs to ``max_tokens`` or end-of-sequence as before.
"""

from __future__ import annotations

from typing import Any

from votabench.answer import is_complete as answer_complete


def answer_stopping_criteria(tokenizer: Any, prompt_len: int) -> Any:
    """A ``StoppingCriteria`` for ``generate``: each sequence stops on its own once its answer is complete
    (transformers pads the finished ones); the batch ends when every sequence has stopped."""
    import torch
    from transformers import StoppingCriteria

    class AnswerComplete(StoppingCriteria):
        def __init__(self) -> None:
            self.done: torch.Tensor | None = None

        def __call__(self, input_ids: torch.Tensor, scores: Any, **kwargs: Any) -> torch.Tensor:
            if self.done is None or self.done.shape[0] != input_ids.shape[0]:
                self.done = torch.zeros(input_ids.shape[0], dtype=torch.bool, device=input_ids.device)
            last = input_ids[:, -1].tolist()
            for i, tok in enumerate(last):
                if self.done[i]:
                    continue
                # Decode the whole answer only when a newline arrives: a field can only become final then.
                if "\n" in tokenizer.decode([tok], skip_special_tokens=True):
                    text = tokenizer.decode(input_ids[i, prompt_len:], skip_special_tokens=True)
                    if answer_complete(text):
                        self.done[i] = True
            return self.done.clone()

    return AnswerComplete()
