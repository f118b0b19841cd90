"""OpenAI-compatible chat-completions policy and judge (extra ``[openai]``): vLLM, SGLang, OpenAI."""

# What `votabench list` checks (without importing) before it calls this plugin's entries available.
REQUIRES = ("aiohttp",)
EXTRA = "openai"
