"""The transformers backend on tiny random LLaVA and Qwen2.5-VL models built in code (no download)."""
from __future__ import annotations

import pickle

import pytest

from tests.tiny_models import tiny_model  # noqa: F401  (also skips without torch/transformers)
from gvl.backends.transformers import TransformersBackend, chat_messages
from gvl.errors import InputError, RequestTimeout
from gvl.types import ImagePart, Prompt, TextPart
from tests.wire_servers import grey_image


def prompt(*levels: int, system: str | None = None) -> Prompt:
    parts = [TextPart("Initial robot scene:"), ImagePart(grey_image(levels[0]))]
    for i, level in enumerate(levels[1:], 1):
        parts += [TextPart(f"Frame {i}:"), ImagePart(grey_image(level))]
    return Prompt(tuple(parts), system=system)


@pytest.fixture(scope="module")
def backend(tiny_model):
    return TransformersBackend(str(tiny_model), device="cpu", max_new_tokens=6, batch_size=2,
                               local_files_only=True, logprobs=True, top_logprobs=3)


def test_chat_messages_keep_the_prompts_order():
    messages = chat_messages(prompt(10, 20, system="Be brief."))
    assert [m["role"] for m in messages] == ["system", "user"]
    assert [item["type"] for item in messages[1]["content"]] == ["text", "image", "text", "image"]
    assert messages[1]["content"][2]["text"] == "Frame 1:"
    assert messages[1]["content"][3]["image"].getpixel((0, 0))[0] in range(17, 24)


def test_template_places_each_image_after_its_label(backend):
    processor, _ = backend.load()
    text = processor.apply_chat_template([chat_messages(prompt(10, 20, 30))], add_generation_prompt=True,
                                         tokenize=False)[0]
    token = processor.image_token
    scene, frame1, frame2 = text.index("Initial robot scene:"), text.index("Frame 1:"), text.index("Frame 2:")
    images = [i for i in range(len(text)) if text.startswith(token, i)]
    assert len(images) == 3
    assert scene < images[0] < frame1 < images[1] < frame2 < images[2]


def test_generate_records_usage_finish_and_greedy_logprobs(backend):
    processor, _ = backend.load()
    completion = backend.complete(prompt(10, 200))
    inputs = processor.apply_chat_template([chat_messages(prompt(10, 200))], add_generation_prompt=True,
                                           tokenize=True, return_dict=True, return_tensors="pt")
    assert completion.usage.input_tokens == inputs["input_ids"].shape[1]
    assert 1 <= completion.usage.output_tokens <= 6
    assert completion.finish_reason in ("stop", "length") and completion.model == backend.model
    assert len(completion.logprobs) == completion.usage.output_tokens
    for token in completion.logprobs:  # greedy: the chosen token is the most likely one
        assert token.logprob <= 0 and token.top[0][1] == pytest.approx(token.logprob, abs=1e-5)
    assert backend.complete(prompt(10, 200)) == completion  # greedy is repeatable


def test_batched_generation_with_left_padding_matches_one_by_one(backend):
    prompts = [prompt(10, 200), prompt(90), prompt(30, 60, 90)]
    batched = backend.complete_batch(prompts)
    single = [backend.complete(p) for p in prompts]
    assert [c.text for c in batched] == [c.text for c in single]
    assert [c.usage for c in batched] == [c.usage for c in single]


def test_loads_once(backend):
    first = backend.load()
    backend.complete(prompt(5))
    assert backend.load()[1] is first[1]


def test_timeout_stops_generation(tiny_model):
    slow = TransformersBackend(str(tiny_model), device="cpu", max_new_tokens=400, local_files_only=True, timeout=1e-6)
    with pytest.raises(RequestTimeout):
        slow.complete(prompt(10, 20))


def test_pickles_settings_not_weights(backend):
    data = pickle.dumps(backend)
    assert len(data) < 2000
    assert pickle.loads(data).cache_key() == backend.cache_key()


def test_unknown_model_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="cannot load model"):
        TransformersBackend(str(tmp_path / "nothing-here"), local_files_only=True).complete(prompt(1))


def test_dtype_and_attention_options_reach_the_model(tiny_model):
    import torch

    backend = TransformersBackend(str(tiny_model), device="cpu", dtype="bfloat16", attn_implementation="eager",
                                  max_new_tokens=2, local_files_only=True)
    _, model = backend.load()
    assert model.dtype == torch.bfloat16
    assert model.config._attn_implementation == "eager"
    assert backend.complete(prompt(10, 20)).usage.output_tokens >= 1


def test_bad_dtype_is_an_input_error():
    with pytest.raises(InputError, match="dtype"):
        TransformersBackend("Qwen/Qwen2.5-VL-7B-Instruct", dtype="float8")
