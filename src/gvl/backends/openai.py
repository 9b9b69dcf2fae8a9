"""OpenAI-protocol transport: chat completions for every server that speaks it, or OpenAI's Responses API.

Most ways of running a VLM expose the OpenAI chat-completions wire format, so this one
module serves them all; only `base_url` (and whether a key is needed) changes:

    OpenAI      base_url=None (https://api.openai.com/v1)      key: OPENAI_API_KEY
    vLLM        http://localhost:8000/v1   (`vllm serve MODEL`)             no key needed
    SGLang      http://localhost:30000/v1  (`python -m sglang.launch_server`) no key needed
    Ollama      http://localhost:11434/v1  (`ollama serve`; model e.g. qwen2.5vl:7b) no key
    LM Studio   http://localhost:1234/v1   (its local server tab)           no key needed
    OpenRouter  https://openrouter.ai/api/v1                        key: OPENAI_API_KEY

`api="responses"` speaks OpenAI's Responses API (`/v1/responses`, its current API for
reasoning models) instead of chat completions; `gvl.backends.openai_responses` translates
the request and the answer, all else (SDK, errors, keys) is shared.

`base_url` may also come from OPENAI_BASE_URL. Against any server other than OpenAI's own
a missing key is replaced by a placeholder, because self-hosted servers accept anything;
a server that does want a key then answers 401, which surfaces as a PermanentError.

The backend is a thin transport (see `gvl.types.Backend`): it never retries (the SDK's own
retries are switched off, `gvl.client` retries once for every backend) and it maps the
SDK's exceptions onto `gvl.errors`. Error messages are scrubbed of the API key because
some servers echo the credentials they rejected.
"""
from __future__ import annotations

import base64
import json
import os
from typing import Any, Literal, Mapping
from urllib.parse import urlsplit

import openai
from openai.types.chat import ChatCompletion
from openai.types.responses import Response

from gvl.backends import openai_responses
from gvl.backends.base import SettingsBackend, error_for_status, retry_after_seconds, scrub
from gvl.errors import BackendError, ConnectionFailure, InputError, RequestTimeout, ServerError
from gvl.types import Completion, ImagePart, Prompt, TextPart, TokenLogprob, Usage

OPENAI_HOST = "api.openai.com"
PLACEHOLDER_KEY = "not-needed"
API = Literal["chat", "responses"]
# Where each API posts, what its answer parses into; and the SDK's own `create` options.
_ROUTES = {"chat": ("/chat/completions", ChatCompletion), "responses": ("/responses", Response)}
_BEARER_AUTH: Any = {"security": {"bearer_auth": True}}


class OpenAIBackend(SettingsBackend):
    """Any OpenAI-protocol chat model, called through the official `openai` SDK.

    `temperature=None` or `max_tokens=None` leave the parameter out of the request, for
    models that reject it (OpenAI's reasoning models accept only the default temperature).
    `api` picks chat completions (default) or the Responses API.
    """

    family = "openai"
    _key_fields = ("base_url", "temperature", "max_tokens", "logprobs", "top_logprobs", "extra_body")

    def __init__(
        self,
        model: str,
        *,
        base_url: str | None = None,
        api_key: str | None = None,
        temperature: float | None = 0.0,
        max_tokens: int | None = 4096,
        timeout: float = 120.0,
        logprobs: bool = False,
        top_logprobs: int = 0,
        extra_body: dict | None = None,
        api: API = "chat",
    ):
        if api not in ("chat", "responses"):
            raise InputError(f"unknown OpenAI API {api!r}: chat or responses")
        self.model = model
        self.api = api
        self.base_url = (base_url or os.environ.get("OPENAI_BASE_URL") or "").rstrip("/") or None
        self.temperature = temperature
        self.max_tokens = max_tokens
        self.timeout = timeout
        self.logprobs = logprobs
        self.top_logprobs = top_logprobs
        self.extra_body = dict(extra_body or {})
        self._api_key = api_key or os.environ.get("OPENAI_API_KEY") or self._placeholder_key()
        # the resolved URL and key, so a worker process needs neither environment variable
        self._options = dict(
            base_url=self.base_url, api_key=self._api_key, temperature=temperature, max_tokens=max_tokens,
            timeout=timeout, logprobs=logprobs, top_logprobs=top_logprobs, extra_body=self.extra_body, api=api,
        )
        self._client = openai.OpenAI(
            api_key=self._api_key, base_url=self.base_url, timeout=timeout, max_retries=0
        )

    def _placeholder_key(self) -> str:
        if self._is_openai():
            raise InputError(
                "no OpenAI API key: set OPENAI_API_KEY or pass api_key "
                "(or point base_url at a self-hosted server, which needs none)"
            )
        return PLACEHOLDER_KEY

    def _is_openai(self) -> bool:
        return self.base_url is None or urlsplit(self.base_url).hostname == OPENAI_HOST

    # ------------------------------------------------------------------ contract

    def complete(self, prompt: Prompt) -> Completion:
        # `post` (the SDK's route for a request built by hand) rather than `create`: `create`
        # first walks the request through the SDK's type-driven transform (key aliases, dates),
        # which leaves these plain strings as they are and costs ~3 ms of CPU per 8-image
        # request under the GIL, a third of the client's work per answer. Same client,
        # authentication, timeouts, errors and parsed answer; a test compares what a server gets.
        path, answer_type = _ROUTES[self.api]
        try:
            response = self._client.post(path, body=self.request(prompt), cast_to=answer_type, options=_BEARER_AUTH)
        except openai.APIError as exc:
            raise self._map_error(exc) from None
        except json.JSONDecodeError as exc:
            raise ServerError(f"the server's answer is not JSON: {exc}") from None
        if self.api == "responses":
            return openai_responses.completion(response)
        return _completion(response)

    def cache_key(self) -> Mapping[str, Any]:
        # chat runs keep the keys they always had; a Responses answer is cached apart
        key = super().cache_key()
        return {**key, "api": self.api} if self.api != "chat" else key

    # ------------------------------------------------------------------ request

    def request(self, prompt: Prompt) -> dict[str, Any]:
        """The JSON body posted for `prompt`: the arguments of `chat.completions.create` (or
        `responses.create`) with `extra_body` merged in, as the SDK merges it."""
        if self.api == "responses":
            return openai_responses.request(self.model, prompt, temperature=self.temperature,
                                            max_tokens=self.max_tokens, logprobs=self.logprobs,
                                            top_logprobs=self.top_logprobs, extra_body=self.extra_body)
        messages: list[dict[str, Any]] = []
        if prompt.system:
            messages.append({"role": "system", "content": prompt.system})
        messages.append({"role": "user", "content": [_content_part(p) for p in prompt.parts]})
        kwargs: dict[str, Any] = {"model": self.model, "messages": messages}
        if self.temperature is not None:
            kwargs["temperature"] = self.temperature
        if self.max_tokens is not None:
            # OpenAI itself deprecated `max_tokens` (its reasoning models reject it); every
            # other OpenAI-protocol server knows `max_tokens`, not always the new name.
            kwargs["max_completion_tokens" if self._is_openai() else "max_tokens"] = self.max_tokens
        if self.logprobs:
            kwargs["logprobs"] = True
            if self.top_logprobs:
                kwargs["top_logprobs"] = self.top_logprobs
        return {**kwargs, **self.extra_body}

    # ------------------------------------------------------------------ errors

    def _map_error(self, exc: openai.APIError) -> BackendError:
        message = self._scrub(_describe(exc))
        if isinstance(exc, openai.APITimeoutError):
            return RequestTimeout(f"no answer within {self.timeout:g} s")
        if isinstance(exc, openai.APIConnectionError):
            return ConnectionFailure(message)
        if isinstance(exc, openai.APIStatusError):
            return error_for_status(exc.status_code, message, retry_after_seconds(exc.response.headers))
        # A 2xx body the SDK could not read: a misbehaving proxy or server, worth another try.
        return ServerError(message)

    def _scrub(self, text: str) -> str:
        return scrub(text, self._api_key if self._api_key != PLACEHOLDER_KEY else None)


def _content_part(part: TextPart | ImagePart) -> dict[str, Any]:
    if isinstance(part, TextPart):
        return {"type": "text", "text": part.text}
    data = base64.b64encode(part.data).decode("ascii")
    return {"type": "image_url", "image_url": {"url": f"data:{part.mime_type};base64,{data}"}}


def _completion(response: Any) -> Completion:
    choices = getattr(response, "choices", None)
    if not choices:
        # Some gateways (OpenRouter among them) answer 200 with an error object and no choices.
        problem = getattr(response, "error", None) or "no error given"
        raise ServerError(f"the server's answer has no choices: {str(problem)[:200]}")
    choice = choices[0]
    message = choice.message
    # A structured refusal arrives with no content; its text lets the parser say "refused".
    text = (message.content if message is not None else None) or getattr(message, "refusal", None) or ""
    return Completion(
        text=text,
        usage=_usage(getattr(response, "usage", None)),
        model=getattr(response, "model", None),
        finish_reason=choice.finish_reason,
        logprobs=_logprobs(choice.logprobs),
    )


def _usage(usage: Any) -> Usage:
    if usage is None:
        return Usage()
    return Usage(input_tokens=usage.prompt_tokens or 0, output_tokens=usage.completion_tokens or 0)


def _logprobs(logprobs: Any) -> tuple[TokenLogprob, ...] | None:
    content = getattr(logprobs, "content", None) if logprobs is not None else None
    if content is None:
        return None
    return tuple(
        TokenLogprob(
            token=item.token,
            logprob=float(item.logprob),
            top=tuple((alt.token, float(alt.logprob)) for alt in (item.top_logprobs or ())),
        )
        for item in content
    )


def _describe(exc: openai.APIError) -> str:
    if isinstance(exc, openai.APIStatusError):
        return f"HTTP {exc.status_code}: {exc.message}"
    cause = f" ({exc.__cause__})" if exc.__cause__ else ""
    return f"{type(exc).__name__}: {exc.message}{cause}"
