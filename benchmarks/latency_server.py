"""A fast OpenAI-protocol model for throughput benchmarks: a fixed latency, GVL answers, in-flight counts.

It answers every chat completion after `--latency` seconds, as many at once as arrive,
with a GVL answer for each "Frame N:" label of the request (progress rising with N), and
decodes no image, so its own CPU stays out of the client's measurement. GET /stats gives
the requests received and in flight over time (time-weighted mean and 10th percentile,
from the first request's arrival to the last one's answer). Run as a process of its own:

    python benchmarks/latency_server.py --latency 0.4      # prints "listening on 127.0.0.1:PORT"
"""
from __future__ import annotations

import argparse
import json
import re
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

LABEL = re.compile(r"Frame\s*(\d+)\s*:\s*$")


def answer(body: dict) -> str:
    """The paper's answer format for every labelled image of the last user message."""
    content = [m for m in body.get("messages", []) if m.get("role") == "user"][-1]["content"]
    labels, previous = [], ""
    for part in content if isinstance(content, list) else []:
        if part.get("type") == "text":
            previous = part["text"]
        elif part.get("type") == "image_url":
            found = LABEL.findall(previous.strip())
            if found:
                labels.append(int(found[-1]))
            previous = ""
    return "\n".join(f"Frame {n}: Frame Description: the robot moves, Task Completion Percentages: "
                     f"{min(100, 3 * n)}%" for n in labels)


def in_flight_stats(events: list[tuple[float, int]]) -> dict:
    """Time-weighted mean and 10th percentile of the requests in flight, from +1/-1 events."""
    if not events:
        return {"mean": 0.0, "p10": 0.0}
    events = sorted(events)
    times = np.array([t for t, _ in events])
    level = np.cumsum([d for _, d in events])[:-1]
    weights = np.diff(times)
    if weights.sum() <= 0:
        return {"mean": 0.0, "p10": 0.0}
    order = np.argsort(level)
    cumulative = np.cumsum(weights[order]) / weights.sum()
    return {"mean": float((level * weights).sum() / weights.sum()),
            "p10": float(level[order][np.searchsorted(cumulative, 0.1)])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--latency", type=float, default=0.4)
    parser.add_argument("--port", type=int, default=0)
    args = parser.parse_args()
    lock = threading.Lock()
    events: list[tuple[float, int]] = []
    count = [0]

    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"
        # As real servers (uvicorn, vLLM) do: else the body, written after the headers, waits for the
        # client's delayed ACK, +40 ms on every answer on a keep-alive connection.
        disable_nagle_algorithm = True

        def log_message(self, *_):
            pass

        def send(self, payload: dict) -> None:
            data = json.dumps(payload).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def do_GET(self):
            with lock:
                self.send({"requests": count[0], "in_flight": in_flight_stats(events)})

        def do_POST(self):
            arrived = time.monotonic()
            body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            with lock:
                count[0] += 1
                events.append((arrived, 1))
            text = answer(body)
            time.sleep(max(0.0, args.latency - (time.monotonic() - arrived)))
            with lock:
                events.append((time.monotonic(), -1))
            self.send({"id": "x", "object": "chat.completion", "created": 0, "model": body.get("model", "m"),
                       "choices": [{"index": 0, "finish_reason": "stop",
                                    "message": {"role": "assistant", "content": text}}],
                       "usage": {"prompt_tokens": 1000, "completion_tokens": 100, "total_tokens": 1100}})

    server = ThreadingHTTPServer(("127.0.0.1", args.port), Handler)
    server.daemon_threads = True
    print(f"listening on 127.0.0.1:{server.server_address[1]}", flush=True)
    server.serve_forever()


if __name__ == "__main__":
    main()
