"""A real local HTTP server speaking OpenAI's wire formats (chat completions and Responses), for tests.

Tests of anything that talks to an OpenAI-protocol model (the backend, the client, the
GVL estimator, the conformance suite) run against this server when ../shared and its
replay server are absent. It is a real socket on 127.0.0.1 (stdlib `http.server`, one
thread per connection, port 0), so the official SDK, httpx and timeouts are exercised
for real; nothing is patched.

Use it through the fixture (import it into your test module, as with any fixture):

    from tests.openai_server import openai_server, ok, error, hang, drop   # noqa: F401

    def test_something(openai_server):
        openai_server.enqueue(error(429, headers={"Retry-After": "2"}), ok("Frame 1: ... 40%"))
        backend = OpenAIBackend("test-model", base_url=openai_server.base_url, api_key="sk-x")
        ...
        assert openai_server.count == 2
        first = openai_server.requests[0]
        first.body["model"], first.messages, first.images, first.headers["authorization"]

API
- `OpenAIServer(handler=None)`: `start()`/`stop()` or use it as a context manager;
  `base_url` ("http://127.0.0.1:PORT/v1", for the SDK), `root`, `port`.
- Replies: `enqueue(*replies)` queues scripted `Reply`s, served one per POST in order;
  when the queue is empty `handler(request) -> Reply` answers (assign
  `server.handler = ...` or pass it in). The default handler answers `ok("ok")`.
- `Reply(status=200, body=dict|str|bytes, headers={}, delay=0.0, drop=False)`; helpers:
  `ok(text, usage=(prompt, completion) | None, finish_reason="stop", logprobs=None,
  model=None, refusal=None)` (text None: an empty answer),
  `error(status, message, headers=None)` (OpenAI's error JSON; e.g. 429 with
  `{"Retry-After": "2"}` or `{"retry-after-ms": "1500"}`, 500, 401), `hang(seconds, then=ok())`
  (answers `then` only after `seconds`: longer than a client's timeout, it is a timeout; the
  wait ends early when the server stops), `drop()` (closes the connection without a
  response: a connection error). `chat_completion(...)` builds the 200 JSON body alone.
- Records: `requests` (a copy, in arrival order) of `ReceivedRequest(method, path,
  headers, body, raw)`: `headers` lower-cased, `body` the parsed JSON, `raw` the bytes;
  conveniences `messages`, `user_parts` (the last user message's content parts, in
  order), `texts`, `images` (decoded bytes of every image_url data URL, in order).
  `count` is the number of POSTs received: the proof of "zero network calls".
  `query_frames(request)` gives a GVL prompt's query images with their frame labels.
- `ContinuationScorer`: an `OpenAIBackend` that can `score_continuation` (one POST per
  score; reply with `scored(logprob)`), to test `Client.score` and TOPReward's exact path.
- GET .../models lists one model, as OpenAI-protocol servers do.
- Responses API: a POST to `.../responses` is recorded as is (`body` holds `input`,
  `instructions`, ...), and the conveniences read it as if it were chat (`messages` has
  the instructions as a system message, `user_parts` the input's `input_text` /
  `input_image` items as `text` / `image_url` parts), so one test handler serves both
  APIs. A chat.completion reply to such a request is sent as the `response` object that
  says the same (`as_response`): text as `output_text`, a refusal as a `refusal` item,
  finish reason `content_filter` / `length` as an `incomplete` response, logprobs and
  usage in the Responses shape. Error replies are the same JSON in both APIs.
"""
from __future__ import annotations

import base64
import json
import re
import threading
import time
from dataclasses import dataclass, field, replace
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable, Mapping

import pytest

from gvl.backends.openai import OpenAIBackend
from gvl.types import Completion, Prompt, TextPart


@dataclass(frozen=True)
class Reply:
    status: int = 200
    body: Any = None
    headers: Mapping[str, str] = field(default_factory=dict)
    delay: float = 0.0
    drop: bool = False


@dataclass(frozen=True)
class ReceivedRequest:
    method: str
    path: str
    headers: Mapping[str, str]
    body: Any
    raw: bytes

    @property
    def is_responses(self) -> bool:
        return self.path.split("?")[0].rstrip("/").endswith("/responses")

    @property
    def messages(self) -> list[dict]:
        if not isinstance(self.body, dict):
            return []
        if self.is_responses:
            return _chat_messages(self.body)
        return list(self.body.get("messages", []))

    @property
    def user_parts(self) -> list[dict]:
        users = [m for m in self.messages if m.get("role") == "user"]
        content = users[-1]["content"] if users else []
        return [{"type": "text", "text": content}] if isinstance(content, str) else list(content)

    @property
    def texts(self) -> list[str]:
        return [p["text"] for p in self.user_parts if p.get("type") == "text"]

    @property
    def images(self) -> list[bytes]:
        return [decode_data_url(p["image_url"]["url"]) for p in self.user_parts if p.get("type") == "image_url"]


def _chat_messages(body: dict) -> list[dict]:
    """A Responses request's `instructions` and `input` as chat messages."""
    messages = [{"role": "system", "content": body["instructions"]}] if body.get("instructions") else []
    items = body.get("input")
    for item in [{"role": "user", "content": items}] if isinstance(items, str) else items or []:
        content = item.get("content")
        if isinstance(content, list):
            content = [{"type": "text", "text": p.get("text")} if p.get("type") == "input_text" else
                       {"type": "image_url", "image_url": {"url": p.get("image_url")}} if p.get("type") == "input_image"
                       else p for p in content]
        messages.append({"role": item.get("role", "user"), "content": content})
    return messages


def as_response(body: dict) -> dict:
    """The Responses API's `response` object saying what chat.completion `body` says."""
    choice = body["choices"][0]
    message = choice["message"]
    content: list[dict] = []
    if message.get("refusal"):
        content.append({"type": "refusal", "refusal": message["refusal"]})
    if message.get("content") is not None:
        logprobs = (choice.get("logprobs") or {}).get("content")
        content.append({"type": "output_text", "text": message["content"], "annotations": [],
                        **({"logprobs": logprobs} if logprobs is not None else {})})
    incomplete = {"content_filter": "content_filter", "length": "max_output_tokens"}.get(choice["finish_reason"])
    response = {
        "id": "resp-test", "object": "response", "created_at": body["created"], "model": body["model"],
        "status": "incomplete" if incomplete else "completed",
        "incomplete_details": {"reason": incomplete} if incomplete else None, "error": None,
        "output": [{"type": "message", "id": "msg-test", "role": "assistant",
                    "status": "incomplete" if incomplete else "completed", "content": content}],
        "parallel_tool_calls": True, "tool_choice": "auto", "tools": [],
    }
    if "usage" in body:
        usage = body["usage"]
        response["usage"] = {"input_tokens": usage["prompt_tokens"], "output_tokens": usage["completion_tokens"],
                             "total_tokens": usage["total_tokens"], "input_tokens_details": {"cached_tokens": 0},
                             "output_tokens_details": {"reasoning_tokens": 0}}
    return response


def query_frames(request: ReceivedRequest) -> list[tuple[int, bytes]]:
    """(label, image) of each query frame of a GVL prompt: the images after the query
    instruction, each with the number of the "Frame i:" text just before it."""
    out, in_query, last_text = [], False, ""
    for part in request.user_parts:
        if part["type"] == "text":
            last_text = part["text"]
            in_query = in_query or "Now, for the task" in last_text
        elif in_query:
            label = re.findall(r"Frame\s*(\d+)\s*:\s*$", last_text)
            if label:
                out.append((int(label[-1]), decode_data_url(part["image_url"]["url"])))
    return out


def decode_data_url(url: str) -> bytes:
    header, _, data = url.partition(",")
    if not header.startswith("data:") or not header.endswith(";base64"):
        raise ValueError(f"not a base64 data URL: {url[:40]!r}")
    return base64.b64decode(data, validate=True)


def chat_completion(
    text: str | None = "ok",
    *,
    usage: tuple[int, int] | None = (10, 5),
    finish_reason: str = "stop",
    logprobs: list[dict] | None = None,
    model: str | None = None,
    refusal: str | None = None,
) -> dict:
    """A chat.completion body; `logprobs` is OpenAI's `choices[0].logprobs.content` list."""
    choice = {
        "index": 0,
        "message": {"role": "assistant", "content": text, "refusal": refusal},
        "finish_reason": finish_reason,
        "logprobs": None if logprobs is None else {"content": logprobs, "refusal": None},
    }
    body = {
        "id": "chatcmpl-test", "object": "chat.completion", "created": int(time.time()),
        "model": model or "test-model", "choices": [choice],
    }
    if usage is not None:
        body["usage"] = {"prompt_tokens": usage[0], "completion_tokens": usage[1], "total_tokens": sum(usage)}
    return body


def ok(text: str | None = "ok", **options: Any) -> Reply:
    return Reply(200, chat_completion(text, **options))


def error(status: int, message: str = "scripted failure", headers: Mapping[str, str] | None = None) -> Reply:
    kind = {429: "rate_limit_error", 401: "authentication_error"}.get(status, "server_error" if status >= 500 else "invalid_request_error")
    return Reply(status, {"error": {"message": message, "type": kind, "param": None, "code": None}}, headers or {})


def hang(seconds: float, then: Reply | None = None) -> Reply:
    base = then or ok()
    return Reply(base.status, base.body, base.headers, delay=seconds)


def drop() -> Reply:
    return Reply(drop=True)


def answer_every_label(request: ReceivedRequest) -> Reply:
    """A GVL-style model that answers every 'Frame N:' label it is shown with N x 5 percent."""
    labels = [int(n) for text in request.texts for n in re.findall(r"Frame\s*(\d+)\s*:\s*$", text)]
    lines = [f"Frame {n}: Frame Description: a frame, Task Completion Percentages: {5 * n}%" for n in labels]
    return ok("\n".join(lines), usage=(1000, 50))


def scored(logprob: float, usage: tuple[int, int] = (50, 1)) -> Reply:
    """The answer `ContinuationScorer` reads as a scored "True": one token with its log-probability."""
    return ok("True", usage=usage, logprobs=[{"token": "True", "logprob": logprob, "bytes": None, "top_logprobs": []}])


class ContinuationScorer(OpenAIBackend):
    """An OpenAI-protocol backend that also scores a continuation (as a vLLM server can, by
    echoing it), one HTTP request to this server per score: a test counts them for real."""

    def score_continuation(self, prompt: Prompt, continuation: str) -> Completion:
        answer = self.complete(Prompt((*prompt.parts, TextPart(continuation)), prompt.system))
        return replace(answer, text=continuation, finish_reason="scored")


def _default_handler(request: ReceivedRequest) -> Reply:
    return ok("ok", model=request.body.get("model") if isinstance(request.body, dict) else None)


class OpenAIServer:
    def __init__(self, handler: Callable[[ReceivedRequest], Reply] | None = None):
        self.handler = handler or _default_handler
        self._queue: list[Reply] = []
        self._requests: list[ReceivedRequest] = []
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> "OpenAIServer":
        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), _make_handler(self))
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(
            target=self._httpd.serve_forever, kwargs={"poll_interval": 0.02}, name="openai-test-server", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stopping.set()
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._thread.join(timeout=5)
            self._httpd = None

    def __enter__(self) -> "OpenAIServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def port(self) -> int:
        return self._httpd.server_address[1]

    @property
    def root(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def base_url(self) -> str:
        return f"{self.root}/v1"

    # ---------------------------------------------------------------- script and records

    def enqueue(self, *replies: Reply) -> None:
        with self._lock:
            self._queue.extend(replies)

    @property
    def requests(self) -> list[ReceivedRequest]:
        with self._lock:
            return list(self._requests)

    @property
    def count(self) -> int:
        with self._lock:
            return len(self._requests)

    def _receive(self, request: ReceivedRequest) -> Reply:
        with self._lock:
            self._requests.append(request)
            scripted = self._queue.pop(0) if self._queue else None
        if scripted is not None:
            return scripted
        try:
            return self.handler(request)
        except Exception as exc:  # show a broken test handler as a server error, not a hang
            return error(500, f"test handler raised {type(exc).__name__}: {exc}")


def _make_handler(server: OpenAIServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"
        # As real servers (uvicorn, vLLM) do: else the body, written after the headers, waits for the
        # client's delayed ACK, +40 ms on every answer on a keep-alive connection.
        disable_nagle_algorithm = True

        def log_message(self, *args) -> None:
            pass

        def do_GET(self) -> None:
            if self.path.rstrip("/").endswith("/models"):
                return self._send(Reply(200, {"object": "list", "data": [{"id": "test-model", "object": "model"}]}))
            self._send(error(404, f"no route {self.path}"))

        def do_POST(self) -> None:
            raw = self.rfile.read(int(self.headers.get("Content-Length", 0)))
            try:
                body = json.loads(raw)
            except ValueError:
                body = None
            headers = {k.lower(): v for k, v in self.headers.items()}
            request = ReceivedRequest("POST", self.path, headers, body, raw)
            reply = server._receive(request)
            if request.is_responses and isinstance(reply.body, dict) and reply.body.get("object") == "chat.completion":
                reply = Reply(reply.status, as_response(reply.body), reply.headers, reply.delay, reply.drop)
            if reply.delay and server._stopping.wait(reply.delay):
                return self._drop()
            if reply.drop:
                return self._drop()
            try:
                self._send(reply)
            except (BrokenPipeError, ConnectionResetError):  # the client gave up waiting
                self.close_connection = True

        def _drop(self) -> None:
            self.close_connection = True

        def _send(self, reply: Reply) -> None:
            body = reply.body
            data = body if isinstance(body, bytes) else (body if isinstance(body, str) else json.dumps(body)).encode()
            self.send_response(reply.status)
            headers = {"Content-Type": "application/json", **reply.headers}
            for name, value in headers.items():
                self.send_header(name, value)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

    return Handler


@pytest.fixture
def openai_server():
    """A started `OpenAIServer`, stopped after the test."""
    with OpenAIServer() as server:
        yield server
