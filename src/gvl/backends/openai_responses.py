"""OpenAI's Responses API (`POST /v1/responses`): the request and the answer, translated (pure).

Responses is OpenAI's current API for its reasoning models (o3, o4-mini, gpt-5); chat
completions is what every other OpenAI-protocol server speaks. Both carry the same prompt,
so `OpenAIBackend(api="responses")` differs from the chat backend only in these two
translations; the SDK call, the error mapping and the key scrubbing are shared.

- The prompt's parts go, in order, into one user message as `input_text` and
  `input_image` (a base64 data URL) items: each image right after its "Frame N:" label,
  as for every backend. The system text is the request's `instructions`.
- `store=False`: robot videos are not kept on OpenAI's side for later retrieval (the
  API stores responses by default); nothing here needs a stored response.
- The answer: `output_text` items of the message (a `refusal` item's text, when the model
  refused, so the parser classifies it); `incomplete_details.reason` "content_filter" is
  reported as `finish_reason="content_filter"` like the other backends' filtered answers,
  "max_output_tokens" as "length"; a `failed` response is a server-side error mapped by
  its code. Usage is `input_tokens`/`output_tokens` (reasoning tokens included in the
  latter, as they are billed).
"""
from __future__ import annotations

import base64
from typing import Any

from gvl.backends.base import error_for_status
from gvl.errors import BackendError
from gvl.types import Completion, ImagePart, Prompt, TextPart, TokenLogprob, Usage

LOGPROBS_INCLUDE = "message.output_text.logprobs"
# A failed response's error code, as the HTTP status it stands for (anything else: 400).
_FAILED_STATUS = {"server_error": 500, "rate_limit_exceeded": 429}
_FINISH = {"content_filter": "content_filter", "max_output_tokens": "length"}


def request(model: str, prompt: Prompt, *, temperature: float | None, max_tokens: int | None, logprobs: bool,
            top_logprobs: int, extra_body: dict[str, Any]) -> dict[str, Any]:
    """The JSON body of `client.responses.create` for `prompt` (`extra_body` merged in)."""
    kwargs: dict[str, Any] = {
        "model": model,
        "input": [{"role": "user", "content": [_content_part(p) for p in prompt.parts]}],
        "store": False,
    }
    if prompt.system:
        kwargs["instructions"] = prompt.system
    if temperature is not None:
        kwargs["temperature"] = temperature
    if max_tokens is not None:
        kwargs["max_output_tokens"] = max_tokens
    if logprobs:
        kwargs["include"] = [LOGPROBS_INCLUDE]
        if top_logprobs:
            kwargs["top_logprobs"] = top_logprobs
    return {**kwargs, **extra_body}


def _content_part(part: TextPart | ImagePart) -> dict[str, Any]:
    if isinstance(part, TextPart):
        return {"type": "input_text", "text": part.text}
    data = base64.b64encode(part.data).decode("ascii")
    return {"type": "input_image", "image_url": f"data:{part.mime_type};base64,{data}", "detail": "auto"}


def completion(response: Any) -> Completion:
    """A `Completion` from a `Response`; a failed response raises the `gvl.errors` class it means."""
    if getattr(response, "status", None) == "failed":
        raise failure(getattr(response, "error", None))
    texts, refusals, tokens = [], [], []
    for item in getattr(response, "output", None) or ():
        if getattr(item, "type", None) != "message":
            continue  # reasoning summaries, tool calls: not the answer
        for part in getattr(item, "content", None) or ():
            kind = getattr(part, "type", None)
            if kind == "output_text":
                texts.append(part.text or "")
                tokens.extend(getattr(part, "logprobs", None) or ())
            elif kind == "refusal":
                refusals.append(getattr(part, "refusal", "") or "")
    details = getattr(response, "incomplete_details", None)
    reason = getattr(details, "reason", None) if getattr(response, "status", None) == "incomplete" else None
    return Completion(
        text="".join(texts) or "".join(refusals),
        usage=_usage(getattr(response, "usage", None)),
        model=getattr(response, "model", None),
        finish_reason=_FINISH.get(reason, reason) if reason else "stop",
        logprobs=_logprobs(tokens) if tokens else None,
    )


def failure(error: Any) -> BackendError:
    code = getattr(error, "code", None) or "server_error"
    message = f"the response failed: {code}: {getattr(error, 'message', '') or 'no message'}"
    return error_for_status(_FAILED_STATUS.get(str(code), 400), message)


def _usage(usage: Any) -> Usage:
    if usage is None:
        return Usage()
    return Usage(input_tokens=getattr(usage, "input_tokens", 0) or 0,
                 output_tokens=getattr(usage, "output_tokens", 0) or 0)


def _logprobs(tokens: list[Any]) -> tuple[TokenLogprob, ...]:
    return tuple(
        TokenLogprob(token=t.token, logprob=float(t.logprob),
                     top=tuple((alt.token, float(alt.logprob)) for alt in (getattr(t, "top_logprobs", None) or ())))
        for t in tokens
    )
