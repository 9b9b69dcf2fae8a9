"""The embedding (LIV-style) baseline: encoders, goal choices, scaling and failure handling."""
from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib import cbook
from PIL import Image
from scipy.stats import spearmanr

from gvl.encoders import load_encoder
from gvl.errors import InputError
from gvl.estimators import make_estimator
from gvl.estimators.embedding import SIMILARITY_RESOLUTION, EmbeddingValue, scale_similarities
from gvl.sources import ArrayFrames
from gvl.types import Trajectory


def _photo() -> np.ndarray:
    """A real photograph (ships with matplotlib), so features behave as on natural images."""
    with cbook.get_sample_data("grace_hopper.jpg") as handle:
        return np.asarray(Image.open(handle).convert("RGB").resize((160, 120)))


def _morph(count: int) -> np.ndarray:
    """Frames blending from a checkerboard to the photo: each step is closer to the end."""
    photo = _photo().astype(np.float64)
    board = np.kron((np.indices((6, 8)).sum(0) % 2) * 255.0, np.ones((20, 20)))[..., None].repeat(3, axis=2)
    alphas = np.linspace(0.0, 1.0, count)[:, None, None, None]
    return ((1 - alphas) * board + alphas * photo).round().astype(np.uint8)


def _trajectory(frames: np.ndarray, **fields) -> Trajectory:
    return Trajectory(id=fields.pop("id", "morph"), frames=ArrayFrames(frames), **fields)


@pytest.fixture(scope="module")
def lite0():
    return load_encoder("efficientnet-lite0")


def test_lite0_rows_are_unit_length_and_batch_independent(lite0):
    frames = list(_morph(17))  # more than one internal batch of 16
    together = lite0.embed_images(frames)
    alone = lite0.embed_images([frames[16]])
    assert together.shape == (17, 1280) and together.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(together, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(together[16], alone[0], atol=1e-4)
    assert together[0] @ together[0] == pytest.approx(1.0, abs=1e-5)
    assert together[0] @ together[-1] < 0.9  # a checkerboard is not a portrait


def test_lite0_is_loaded_once_per_process(lite0):
    assert load_encoder("efficientnet-lite0") is lite0


def test_lite0_has_no_text_tower(lite0):
    assert not lite0.supports_text
    with pytest.raises(InputError, match="no text tower"):
        lite0.embed_texts(["open the drawer"])


def test_frames_approaching_the_goal_get_rising_values():
    prediction = EmbeddingValue(num_frames=8).predict(_trajectory(_morph(40), task="show the photo"))
    assert prediction.status == "ok" and prediction.estimator == "embedding"
    assert prediction.voc > 0.9
    assert prediction.values[-1] == 1.0 and min(prediction.values) == 0.0
    assert prediction.frame_indices[0] == 0 and prediction.frame_indices[-1] == 39
    assert len(prediction.values) == len(prediction.frame_indices) == len(prediction.descriptions) == 8
    assert "goal:last-frame" in prediction.flags  # auto: no goal image, no text tower
    assert prediction.num_frames_total == 40 and prediction.attempts[0].outcome == "ok"


def test_moving_away_from_a_goal_image_gets_negative_voc():
    # Against its own last frame (the checkerboard) the reversed video still rises ...
    own_goal = EmbeddingValue(num_frames=8).predict(_trajectory(_morph(40)[::-1].copy()))
    assert own_goal.voc > 0.9
    # ... against the photo as the goal image it falls.
    against_photo = EmbeddingValue(num_frames=8, goal="image").predict(
        _trajectory(_morph(40)[::-1].copy(), goal=_morph(40)[-1])
    )
    assert against_photo.voc < -0.9
    assert "goal:image" in against_photo.flags


def test_auto_goal_prefers_the_goal_image():
    frames = _morph(30)
    prediction = EmbeddingValue(num_frames=6).predict(_trajectory(frames, goal=frames[0]))
    assert "goal:image" in prediction.flags
    assert prediction.voc < -0.9  # the goal is where the video started


def test_short_trajectories_use_every_frame():
    prediction = EmbeddingValue(num_frames=30).predict(_trajectory(_morph(4)))
    assert prediction.frame_indices == tuple(range(4))


def test_raw_similarities_are_kept_in_descriptions():
    prediction = EmbeddingValue(num_frames=5).predict(_trajectory(_morph(5)))
    similarities = [float(d.rsplit(" ", 1)[1]) for d in prediction.descriptions]
    assert similarities[-1] == pytest.approx(1.0, abs=1e-4)
    assert spearmanr(similarities, prediction.values).statistic == pytest.approx(1.0)


def test_identical_frames_carry_no_signal():
    frames = np.repeat(_morph(2)[:1], 6, axis=0)
    prediction = EmbeddingValue(num_frames=6).predict(_trajectory(frames))
    assert prediction.values == (0.0,) * 6 and prediction.voc == 0.0
    assert "constant-similarity" in prediction.flags


def test_examples_are_ignored_and_flagged():
    trajectory = _trajectory(_morph(10))
    alone = EmbeddingValue(num_frames=4).predict(trajectory)
    with_examples = EmbeddingValue(num_frames=4).predict(trajectory, examples=[trajectory])
    assert with_examples.values == alone.values and "examples-ignored" in with_examples.flags


class _BrokenFrames:
    def __len__(self) -> int:
        return 50

    def read(self, indices):
        raise OSError("corrupt packet at frame 12")


def test_a_bad_episode_becomes_an_error_prediction():
    prediction = EmbeddingValue().predict(Trajectory(id="broken", frames=_BrokenFrames()))
    assert prediction.status == "error" and prediction.voc is None and prediction.values == ()
    assert "corrupt packet" in prediction.attempts[0].detail and not prediction.ok


def test_missing_goal_image_is_an_error_prediction():
    prediction = EmbeddingValue(goal="image").predict(_trajectory(_morph(5)))
    assert prediction.status == "error" and "no goal image" in prediction.attempts[0].detail


def test_bad_settings_fail_at_construction():
    with pytest.raises(InputError, match="unknown goal mode"):
        EmbeddingValue(goal="sideways")
    with pytest.raises(InputError, match="image-text encoder"):
        EmbeddingValue(goal="text")
    with pytest.raises(InputError, match="num_frames"):
        EmbeddingValue(num_frames=1)
    with pytest.raises(InputError, match="unknown encoder"):
        EmbeddingValue(encoder="resnet-9000")


def test_hub_weights_are_never_downloaded():
    with pytest.raises(InputError, match="not available locally"):
        EmbeddingValue(encoder="hf:gvl-tests/not-in-any-cache-clip")  # a hub id: looked up locally only
    with pytest.raises(InputError, match="open_clip"):
        EmbeddingValue(encoder="open_clip:ViT-B-32/laion2b_s34b_b79k")


def test_made_by_name_and_picklable():
    estimator = make_estimator("embedding", num_frames=4)
    assert isinstance(estimator, EmbeddingValue)
    copy = pickle.loads(pickle.dumps(estimator))
    trajectory = _trajectory(_morph(9))
    assert copy.predict(trajectory).values == estimator.predict(trajectory).values


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1, 1, allow_nan=False), min_size=2, max_size=40))
def test_scaling_stays_in_range_and_keeps_order(similarities):
    array = np.array(similarities)
    scaled = scale_similarities(array)
    assert np.all((scaled >= 0) & (scaled <= 1))
    if np.ptp(array) >= SIMILARITY_RESOLUTION:
        assert scaled.max() == 1.0 and scaled.min() == 0.0
        order = np.argsort(array, kind="stable")
        assert np.all(np.diff(scaled[order]) >= 0)  # increasing map: no pair changes order


# ----------------------------------------------------------------- image-text encoders

_BYTE_CHARS = (
    [chr(b) for b in range(33, 127)] + [chr(b) for b in range(161, 173)]
    + [chr(b) for b in range(174, 256)] + [chr(256 + i) for i in range(68)]
)


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory):
    """A randomly initialised, tiny CLIP saved locally: the hf: path with no download."""
    torch = pytest.importorskip("torch")
    from transformers import CLIPConfig, CLIPImageProcessor, CLIPModel, CLIPProcessor, CLIPTokenizer

    folder = tmp_path_factory.mktemp("tiny-clip")
    vocab = {c: i for i, c in enumerate(_BYTE_CHARS + [c + "</w>" for c in _BYTE_CHARS])}
    start, end = len(vocab), len(vocab) + 1
    vocab.update({"<|startoftext|>": start, "<|endoftext|>": end})
    (folder / "vocab.json").write_text(json.dumps(vocab))
    (folder / "merges.txt").write_text("#version: 0.2\n")
    tokenizer = CLIPTokenizer(str(folder / "vocab.json"), str(folder / "merges.txt"))
    small = dict(hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2)
    config = CLIPConfig(
        text_config=dict(vocab_size=len(vocab), max_position_embeddings=32, bos_token_id=start,
                         eos_token_id=end, pad_token_id=end, **small),
        vision_config=dict(image_size=32, patch_size=8, **small),
        projection_dim=8,
    )
    torch.manual_seed(0)
    CLIPModel(config).save_pretrained(folder)
    processor = CLIPImageProcessor(size={"shortest_edge": 32}, crop_size={"height": 32, "width": 32})
    CLIPProcessor(image_processor=processor, tokenizer=tokenizer).save_pretrained(folder)
    return f"hf:{folder}"


def test_hf_encoder_embeds_images_and_text_in_one_space(tiny_clip):
    encoder = load_encoder(tiny_clip)
    assert encoder.supports_text
    images = encoder.embed_images(list(_morph(3)))
    texts = encoder.embed_texts(["close the laptop", "open the drawer"])
    assert images.shape == (3, 8) and texts.shape == (2, 8)
    np.testing.assert_allclose(np.linalg.norm(np.vstack([images, texts]), axis=1), 1.0, atol=1e-5)
    assert not np.allclose(texts[0], texts[1])


def test_text_goal_scores_frames_against_the_task(tiny_clip):
    trajectory = _trajectory(_morph(8), task="close the laptop")
    auto = EmbeddingValue(encoder=tiny_clip, num_frames=8).predict(trajectory)
    text = EmbeddingValue(encoder=tiny_clip, num_frames=8, goal="text").predict(trajectory)
    assert "goal:text" in auto.flags and auto.values == text.values
    encoder = load_encoder(tiny_clip)
    expected = encoder.embed_images(list(_morph(8))) @ encoder.embed_texts(["close the laptop"])[0]
    np.testing.assert_allclose(text.values, scale_similarities(expected), atol=1e-5)
    assert text.model == tiny_clip


def test_text_goal_without_task_is_an_error_prediction(tiny_clip):
    prediction = EmbeddingValue(encoder=tiny_clip, goal="text").predict(_trajectory(_morph(4)))
    assert prediction.status == "error" and "no task text" in prediction.attempts[0].detail


@pytest.fixture(scope="module")
def tiny_open_clip(tmp_path_factory):
    """A randomly initialised, tiny open_clip model saved as a local checkpoint."""
    open_clip = pytest.importorskip("open_clip")
    torch = pytest.importorskip("torch")
    folder = tmp_path_factory.mktemp("tiny-open-clip")
    config = folder / "gvl-tiny-clip.json"
    config.write_text(json.dumps({
        "embed_dim": 8,
        "vision_cfg": {"image_size": 32, "layers": 1, "width": 16, "patch_size": 8, "head_width": 8},
        "text_cfg": {"context_length": 16, "vocab_size": 49408, "width": 16, "heads": 2, "layers": 1},
    }))
    open_clip.add_model_config(config)
    torch.manual_seed(0)
    model, _, preprocess = open_clip.create_model_and_transforms("gvl-tiny-clip")
    torch.save(model.state_dict(), folder / "weights.pt")
    return f"open_clip:gvl-tiny-clip/{folder / 'weights.pt'}", model.eval(), preprocess


def test_open_clip_encoder_loads_the_given_checkpoint(tiny_open_clip):
    import torch

    spec, model, preprocess = tiny_open_clip
    encoder = load_encoder(spec)
    assert encoder.supports_text and encoder.name == "open_clip:gvl-tiny-clip"
    frames = list(_morph(3))
    with torch.inference_mode():
        expected = model.encode_image(torch.stack([preprocess(Image.fromarray(f)) for f in frames])).numpy()
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(encoder.embed_images(frames), expected, atol=1e-5)  # the saved weights, not fresh ones
    texts = encoder.embed_texts(["close the laptop", "open the drawer"])
    assert texts.shape == (2, 8) and not np.allclose(texts[0], texts[1])
    prediction = EmbeddingValue(encoder=spec, num_frames=3, goal="text").predict(_trajectory(_morph(3), task="close the laptop"))
    assert prediction.status == "ok" and "goal:text" in prediction.flags
