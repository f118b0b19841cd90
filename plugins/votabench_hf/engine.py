"""A local transformers model (text LM or VLM) that generates for a batch of chat prompts in one call.

Shared by the ``hf`` policy and judge. Loading resolves the device and dtype, picks the model class from
the checkpoint's config (a ``vision_config`` means a VLM with a processor), and turns the usual failures
into :class:`ModelLoadError` with a hint: a path that is not a checkpoint, a hub id that is not in the
local cache (downloads are opt-in: :func:`resolve_model`), a model that does not fit in memory.
Generation left-pads the batch, so every lane's answer starts right after its own prompt; planner
answers can stop at the end of their format (``stop_at_answer``). transformers' progress bars stay off.

Prompts go through the checkpoint's own chat template when it has one (the tiny models' ChatML, SmolLM2's,
Qwen's, ...), and are then tokenized without the tokenizer's own special tokens, as the trainer's encoder
does (a template that writes its BOS would otherwise get two). A system message is sent where the
template renders one; a template that drops it or refuses the role renders the conversation without it
(what a model behind a chat server sees), which :attr:`LocalModel.system_supported` tells.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from votabench.wording import opt
from votabench_hf.errors import ModelLoadError as ModelLoadError  # re-exported: raised here, caught by users

DTYPES = ("auto", "float32", "bfloat16", "float16")


@dataclass
class Generation:
    """One batch's answers and what producing them cost."""

    texts: list[list[str]]  # per prompt: its k answers
    prompt_tokens: list[int]
    new_tokens: list[list[int]]
    seconds: float
    cached: list[bool] | None = None  # per prompt, from the cache of model calls (None: no cache in use)


def _is_oom(e: BaseException) -> bool:
    import torch

    text = str(e).lower()
    return isinstance(e, (torch.OutOfMemoryError, MemoryError)) or any(
        m in text for m in ("out of memory", "cannot allocate memory", "can't allocate memory")
    )


def resolve_device(device: str) -> str:
    import torch

    if device != "auto":
        return device
    if torch.cuda.is_available():
        return "cuda"
    if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
        return "mps"
    return "cpu"


def resolve_dtype(dtype: str, device: str) -> Any:
    import torch

    if dtype not in DTYPES:
        raise ModelLoadError(f"dtype must be one of {', '.join(DTYPES)}, got {dtype!r}")
    if dtype == "auto":
        if device.startswith("cuda") and torch.cuda.is_bf16_supported():
            return torch.bfloat16
        return torch.float32  # CPU and MPS: half precision is slow or partial there
    return getattr(torch, dtype)


def _dtype_hint() -> str:
    return opt("--policy-arg dtype=bfloat16", "dtype='bfloat16'")


def downloads_allowed(allow_download: bool = False) -> bool:
    """Hub downloads are opt-in: ``allow_download``, or ``HF_HUB_OFFLINE`` explicitly set to ``0``."""
    return bool(allow_download) or os.environ.get("HF_HUB_OFFLINE", "").strip() == "0"


def resolve_model(model: str, allow_download: bool = False, opt_in: str | None = None) -> Path:
    """The local checkpoint directory for ``model``: a path, a GGUF file (or a folder holding one), or a
    hub id already in the local cache. The one resolver of the ``hf`` policy, the judge and the trainer.

    A GGUF file is converted once to a cached plain checkpoint (:mod:`votabench_hf.gguf_checkpoint`).
    Anything else fails at once, without touching the network, unless downloads are allowed
    (:func:`downloads_allowed`); then the hub id is downloaded. ``opt_in`` names the option to suggest
    (default: ``--allow-download`` in a command, ``allow_download=True`` to the Python API).
    """
    from votabench_hf.gguf_checkpoint import converted_checkpoint, find_gguf

    opt_in = opt_in or opt("--allow-download", "allow_download=True")
    path = Path(model).expanduser()
    gguf = find_gguf(path)
    if gguf is not None:
        return converted_checkpoint(gguf)
    if path.is_dir():
        if not (path / "config.json").is_file():
            raise ModelLoadError(
                f"{path} is a directory but not a checkpoint (it has no config.json, nor a .gguf file)"
            )
        return path
    if path.exists():
        what = opt("--model", "model")
        raise ModelLoadError(f"{path} is a file; {what} must be a checkpoint directory or a .gguf file")
    if model.startswith((".", "/", "~", os.sep)) or model.count("/") > 1:  # a path, not an "org/name" hub id
        raise ModelLoadError(f"model path {model!r} does not exist")
    cached = cached_snapshot(model)
    if cached is not None:
        return cached
    if not downloads_allowed(allow_download):
        raise ModelLoadError(
            f"{opt('--model', 'model')} {model!r} is not a checkpoint directory nor a model in the local hub "
            "cache; give a "
            f"checkpoint path, or pass {opt_in} (or set HF_HUB_OFFLINE=0) to download it from the hub"
        )
    from huggingface_hub import snapshot_download

    try:
        return Path(snapshot_download(model))
    except Exception as e:  # unknown id, no network, gated repo: one line, not the hub's traceback
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:300]
        raise ModelLoadError(f"cannot download {model!r} from the hub: {first}") from None


def chat_template_text(checkpoint: Path) -> str | None:
    """The chat template a checkpoint's files hold, as transformers picks it: ``chat_template.jinja``, then
    ``chat_template.json``, then ``tokenizer_config.json`` (a list of named templates: its ``default``)."""
    jinja = checkpoint / "chat_template.jinja"
    if jinja.is_file():
        return jinja.read_text()
    for name in ("chat_template.json", "tokenizer_config.json"):
        try:
            found = json.loads((checkpoint / name).read_text()).get("chat_template")
        except (OSError, ValueError, AttributeError):
            continue
        template = _default_template(found)
        if template:
            return template
    return None


def _default_template(template: Any) -> str | None:
    if isinstance(template, dict):
        template = template.get("default")
    elif isinstance(template, list):
        named = {t.get("name"): t.get("template") for t in template if isinstance(t, dict)}
        template = named.get("default")
    return template if isinstance(template, str) and template else None


def template_sha256(template: str | None) -> str | None:
    return hashlib.sha256(template.encode()).hexdigest() if template else None


def provenance(model: str, allow_download: bool = False) -> dict[str, Any]:
    """What a run's manifest records about ``model``: the checkpoint folder it resolved to, the chat
    template's sha256 and, for a model converted from a GGUF file, that file's name and sha256."""
    from votabench_hf.gguf_checkpoint import file_sha256, find_gguf

    src = resolve_model(model, allow_download)
    out: dict[str, Any] = {"checkpoint": str(src)}
    out["chat_template_sha256"] = template_sha256(chat_template_text(src))
    gguf = find_gguf(Path(model).expanduser())
    if gguf is not None:
        out.update(gguf_file=gguf.name, gguf_sha256=file_sha256(gguf))
    return out


def cached_snapshot(model: str) -> Path | None:
    """The cached snapshot directory of hub id ``model``, looked up locally (no network), or None."""
    try:
        from huggingface_hub import snapshot_download

        path = Path(snapshot_download(model, local_files_only=True))
    except Exception:  # not cached, or not a valid repo id
        return None
    return path if (path / "config.json").is_file() else None


class LocalModel:
    """A causal LM or VLM with its tokenizer/processor, on one device."""

    def __init__(
        self,
        model: str,
        *,
        device: str = "auto",
        dtype: str = "auto",
        trust_remote_code: bool = False,
        attn_implementation: str | None = None,
        allow_download: bool = False,
        opt_in: str | None = None,
    ) -> None:
        from votabench_hf.quiet import quiet_transformers

        if not model:
            raise ModelLoadError(
                f"the hf policy needs {opt('--model PATH', 'model=PATH')} (a checkpoint directory)"
            )
        src = resolve_model(str(model), allow_download, opt_in)
        with quiet_transformers():
            self._load(str(model), src, device, dtype, trust_remote_code, attn_implementation)

    def _load(
        self, model: str, src: Path, device: str, dtype: str, trust_remote_code: bool, attn: str | None
    ) -> None:
        import torch
        from transformers import AutoConfig

        from votabench_hf.processing import load_processor

        self.source = src
        self.device = resolve_device(device)
        self.dtype = resolve_dtype(dtype, self.device)
        try:
            config = AutoConfig.from_pretrained(src, trust_remote_code=trust_remote_code)
        except (OSError, ValueError) as e:
            raise ModelLoadError(f"cannot load a model config from {model!r}: {e}") from None
        self.vision = getattr(config, "vision_config", None) is not None
        from transformers import AutoModelForCausalLM, AutoModelForImageTextToText

        cls = AutoModelForImageTextToText if self.vision else AutoModelForCausalLM
        kwargs: dict[str, Any] = {"dtype": self.dtype, "trust_remote_code": trust_remote_code}
        if attn:
            kwargs["attn_implementation"] = attn
        try:
            self.model = cls.from_pretrained(src, **kwargs)
            self.model.to(self.device)  # type: ignore[arg-type]  # transformers' @wraps(Module.to) drops self
        except Exception as e:
            if _is_oom(e):
                raise ModelLoadError(
                    f"{model!r} does not fit on {self.device} in {str(self.dtype).removeprefix('torch.')}: "
                    f"{str(e).splitlines()[0][:200]}. Try {_dtype_hint()}, "
                    "another device, or a smaller model; for large models serve them with vLLM and use "
                    f"{opt('--policy openai', 'the openai policy')}"
                ) from None
            if isinstance(e, (OSError, ValueError, KeyError)):
                raise ModelLoadError(f"cannot load {model!r} as {cls.__name__}: {e}") from None
            raise
        self.model.eval()  # type: ignore[no-untyped-call]  # unannotated in transformers
        self.processor = load_processor(src, vision=self.vision)
        self.tokenizer = self.processor.tokenizer
        self.tokenizer.padding_side = "left"  # decoder-only batches: answers start where prompts end
        if self.tokenizer.pad_token is None:
            self.tokenizer.pad_token = self.tokenizer.eos_token
        template = _default_template(getattr(self.processor, "chat_template", None)) or _default_template(
            getattr(self.tokenizer, "chat_template", None)
        )
        self.has_chat_template = template is not None
        self.chat_template_sha256 = template_sha256(template)
        self.system_supported = self._renders_system()
        self.name = str(model)
        self._torch = torch

    def __repr__(self) -> str:
        kind = "VLM" if self.vision else "LM"
        return f"LocalModel({self.name!r}, {kind}, device={self.device!r}, dtype={self.dtype})"

    # ------------------------------------------------------------------------------------ prompts
    def render(self, text: str, image: Any = None, system: str | None = None) -> str:
        """One user turn (image first, then text, as the reference) through the chat template, after a
        system message when one is given and the template renders it (:attr:`system_supported`)."""
        if not self.has_chat_template:
            return (system + "\n\n" if system else "") + text
        content: Any = text
        if image is not None and self.vision:
            content = [{"type": "image"}, {"type": "text", "text": text}]
        msgs = ([{"role": "system", "content": system}] if system and self.system_supported else []) + [
            {"role": "user", "content": content}
        ]
        prompt: str = self.processor.apply_chat_template(msgs, tokenize=False, add_generation_prompt=True)
        return prompt

    def _renders_system(self) -> bool:
        """Whether the chat template puts a system message's text into the prompt (some drop it, some
        raise on the role)."""
        if not self.has_chat_template:
            return True  # plain text: the system text is written before the prompt
        probe = "votabench system probe"
        msgs = [{"role": "system", "content": probe}, {"role": "user", "content": "hello"}]
        try:
            rendered = self.processor.apply_chat_template(msgs, tokenize=False, add_generation_prompt=True)
        except Exception:  # jinja's TemplateError from raise_exception("System role not supported"), ...
            return False
        return probe in str(rendered)

    # ------------------------------------------------------------------------------------ generation
    def generate(
        self,
        prompts: Sequence[str],
        images: Sequence[Any] | None = None,
        *,
        max_new_tokens: int = 256,
        temperature: float = 0.0,
        k: int = 1,
        top_p: float | None = None,
        stop_at_answer: bool = False,
    ) -> Generation:
        """Answers for rendered prompts (``images[i]``: prompt i's image or None), in one ``generate``.

        ``stop_at_answer``: each answer stops once its ``Action:`` / ``Object:`` lines are complete
        (:mod:`votabench_hf.stopping`) instead of running to ``max_new_tokens``.
        """
        torch = self._torch
        t0 = time.perf_counter()
        imgs = [im for im in (images or []) if im is not None] if self.vision else []
        # A rendered chat template holds every special token the model expects; plain text gets the
        # tokenizer's own (its BOS, say).
        specials = not self.has_chat_template
        if self.vision:
            enc = self.processor(text=list(prompts), images=imgs or None, padding=True, return_tensors="pt",
                                 add_special_tokens=specials)  # fmt: skip
        else:
            enc = self.tokenizer(
                list(prompts), padding=True, return_tensors="pt", add_special_tokens=specials
            )
        enc = {k_: (v.to(self.device) if hasattr(v, "to") else v) for k_, v in dict(enc).items()}
        if "pixel_values" in enc:
            enc["pixel_values"] = enc["pixel_values"].to(self.dtype)
        sampling = temperature > 0
        gen_kwargs: dict[str, Any] = {
            "max_new_tokens": int(max_new_tokens),
            "do_sample": sampling,
            "num_return_sequences": k,
            "pad_token_id": self.tokenizer.pad_token_id,
        }
        if sampling:
            gen_kwargs["temperature"] = float(temperature)
            if top_p is not None:
                gen_kwargs["top_p"] = float(top_p)
        else:  # greedy: silence the checkpoint's sampling defaults instead of warning about them
            gen_kwargs.update({"temperature": None, "top_p": None, "top_k": None})
        if stop_at_answer:
            from transformers import StoppingCriteriaList

            from votabench_hf.stopping import answer_stopping_criteria

            stop = answer_stopping_criteria(self.tokenizer, enc["input_ids"].shape[1])
            gen_kwargs["stopping_criteria"] = StoppingCriteriaList([stop])
        with torch.inference_mode():
            out = self.model.generate(**enc, **gen_kwargs)
        n_in = enc["input_ids"].shape[1]
        new = out[:, n_in:]
        texts = self.tokenizer.batch_decode(new, skip_special_tokens=True)
        pad, eos = self.tokenizer.pad_token_id, _eos_ids(self.model, self.tokenizer)
        lens = [int(sum(1 for t in row.tolist() if t != pad and t not in eos)) for row in new]
        prompt_tokens = [int(x) for x in enc["attention_mask"].sum(dim=1).tolist()]
        grouped = [texts[i * k : (i + 1) * k] for i in range(len(prompts))]
        new_tokens = [lens[i * k : (i + 1) * k] for i in range(len(prompts))]
        return Generation(grouped, prompt_tokens, new_tokens, time.perf_counter() - t0)

    def generate_safely(self, prompts: Sequence[str], images: Sequence[Any] | None, **kw: Any) -> Generation:
        """``generate``, splitting the batch in halves when it runs out of memory (down to one prompt)."""
        try:
            return self.generate(prompts, images, **kw)
        except Exception as e:
            if not _is_oom(e) or len(prompts) == 1:
                raise
            if self.device.startswith("cuda"):
                self._torch.cuda.empty_cache()
        half = len(prompts) // 2
        ims = list(images) if images is not None else [None] * len(prompts)
        a = self.generate_safely(prompts[:half], ims[:half], **kw)
        b = self.generate_safely(prompts[half:], ims[half:], **kw)
        return Generation(a.texts + b.texts, a.prompt_tokens + b.prompt_tokens, a.new_tokens + b.new_tokens,
                          a.seconds + b.seconds)  # fmt: skip


def _eos_ids(model: Any, tokenizer: Any) -> set[int]:
    ids = getattr(model.generation_config, "eos_token_id", None)
    if ids is None:
        ids = tokenizer.eos_token_id
    if ids is None:
        return set()
    return set(ids) if isinstance(ids, (list, tuple)) else {int(ids)}
