"""The PyTorch network against the spec: shapes, the two ways to run it, attention, TAdaConv."""

from __future__ import annotations

import math

import pytest
import torch
from torch.nn import functional as F

from mtt_export.model import MTTrack, push_memory


def _crops(n: int, size: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.rand(n, 3, size, size, generator=gen) * 255


@pytest.mark.parametrize("n", [1, 3])
def test_every_stage_has_the_spec_shape(random_model: MTTrack, n: int) -> None:
    bb = random_model.backbone
    # The spec's backbone table: (search 287, template 127) per stage.
    table = {
        "block1": ((96, 69, 69), (96, 29, 29)),
        "block2": ((256, 32, 32), (256, 12, 12)),
        "block3": ((384, 30, 30), (384, 10, 10)),
        "temporalconv1": ((384, 28, 28), (384, 8, 8)),
        "temporalconv2": ((256, 26, 26), (256, 6, 6)),
    }
    with torch.no_grad():
        for size, column in ((287, 0), (127, 1)):
            x = _crops(n, size, seed=size)
            y1 = bb.block1(x)
            y2 = bb.block2(y1)
            y3 = bb.block3(y2)
            y4, _ = bb.temporalconv1.step(y3, None)
            y5, _ = bb.temporalconv2.step(bb.b_f1(y4), None)
            got = {"block1": y1, "block2": y2, "block3": y3, "temporalconv1": y4,
                   "temporalconv2": y5}
            for stage, shapes in table.items():
                assert tuple(got[stage].shape) == (n, *shapes[column]), stage

        t0, s1, s2, memory, previous, history = random_model.embed_template(
            _crops(n, 127, 1), _crops(n, 287, 2)
        )
        assert tuple(t0.shape) == (n, 256, 6, 6)
        assert tuple(s1.shape) == (n, 384, 2) and tuple(s2.shape) == (n, 384, 2)
        assert tuple(memory.shape) == (n, 3, 256)
        assert tuple(previous.shape) == (n, 256, 6, 6)
        assert tuple(history.shape) == (n, 121, 192)
        from mtt_export.correlation import depthwise_correlation

        feature, _ = bb.step(_crops(n, 287, 3), (s1, s2))
        assert tuple(depthwise_correlation(feature, t0).shape) == (n, 256, 21, 21)
        corr_map, feature, n1, n2 = random_model.correlate(
            _crops(n, 287, 3), s1, s2, t0, memory, previous
        )
        assert tuple(corr_map.shape) == (n, 192, 11, 11)
        assert tuple(feature.shape) == (n, 256, 26, 26)
        cls, quality, loc, history2 = random_model.refine(corr_map, history)
        assert tuple(cls.shape) == (n, 2, 11, 11)
        assert tuple(quality.shape) == (n, 1, 11, 11)
        assert tuple(loc.shape) == (n, 4, 11, 11)
        assert tuple(history2.shape) == (n, 121, 192)


def test_steps_frame_by_frame_equal_the_clip_forward(random_model: MTTrack) -> None:
    n, length = 2, 5  # frame 0 starts the track, 1..3 are previous frames, 4 is current
    template = _crops(n, 127, 10)
    clip = torch.stack([_crops(n, 287, 20 + t) for t in range(length)], dim=1)
    gen = torch.Generator().manual_seed(3)
    centers = 143 + (torch.rand(n, length - 2, 2, generator=gen) - 0.5) * 60
    update = torch.tensor([[True, False, True], [False, True, True]])
    with torch.no_grad():
        expected = random_model.forward_clip(template, clip, centers, update)
        t0, s1, s2, memory, previous, history = random_model.embed_template(template, clip[:, 0])
        for t in range(1, length):
            corr_map, feature, s1, s2 = random_model.correlate(
                clip[:, t], s1, s2, t0, memory, previous
            )
            cls, quality, loc, history = random_model.refine(corr_map, history)
            if t < length - 1:
                memory, previous = random_model.update_memory(
                    memory, previous, feature, centers[:, t - 1], update[:, t - 1]
                )
    for got, want in zip((cls, quality, loc), expected, strict=True):
        assert (got - want).abs().max().item() < 1e-5


def test_clip_forward_depends_on_the_memory_updates(random_model: MTTrack) -> None:
    # Guards the test above: with the random model's beta != 0, the update mask must matter.
    n, length = 1, 4
    template = _crops(n, 127, 10)
    clip = torch.stack([_crops(n, 287, 20 + t) for t in range(length)], dim=1)
    with torch.no_grad():
        on = random_model.forward_clip(template, clip, update=torch.ones(1, 2, dtype=torch.bool))
        off = random_model.forward_clip(template, clip, update=torch.zeros(1, 2, dtype=torch.bool))
    assert (on[0] - off[0]).abs().max().item() > 1e-4


def test_mutual_attention_branches_are_ordinary_attention(random_model: MTTrack) -> None:
    attention = random_model.grader.transformer.decoder[0].attention
    gen = torch.Generator().manual_seed(5)
    c = torch.randn(2, 121, 192, generator=gen)
    h = torch.randn(2, 121, 192, generator=gen)
    with torch.no_grad():
        to_current, to_history = attention(c, h)
        q = attention.split(attention.query(h))
        k = attention.split(attention.key(c))
        v_c = attention.split(attention.value_current(c))
        v_h = attention.split(attention.value_history(h))
        # History branch: standard attention, queries from h, keys and values from c.
        history_ref = F.scaled_dot_product_attention(q, k, v_c)
        # Current branch: the same similarity transposed, i.e. attention with the roles of
        # the two projections swapped: queries c Wk against keys h Wq, values from h.
        sim_t = torch.matmul(k, q.transpose(-1, -2)) / math.sqrt(attention.head_dim)
        current_ref = torch.matmul(torch.softmax(sim_t, dim=-1), v_h)
        assert torch.allclose(to_history, attention.out_history(attention.merge(history_ref)),
                              atol=1e-5)
        assert torch.allclose(to_current, attention.out_current(attention.merge(current_ref)),
                              atol=1e-5)
        assert torch.allclose(
            sim_t, attention.similarity(c, h).transpose(-1, -2), atol=1e-6
        )


def test_channel_scaled_tadaconv_equals_calibrated_weights(random_model: MTTrack) -> None:
    """The export form conv(x*(1+s), W) equals TCTrack's per-sample conv(x, W*(1+s))."""
    layer = random_model.backbone.temporalconv1
    gen = torch.Generator().manual_seed(6)
    x = torch.rand(3, layer.in_channels, 12, 12, generator=gen)
    state = torch.rand(3, layer.in_channels, 2, generator=gen)
    with torch.no_grad():
        out, _ = layer.step(x, state)
        d = x.mean(dim=(2, 3))[:, :, None]
        s, f = layer.calibrate(torch.cat([state, d], dim=2))
        for i in range(3):
            weight = layer.weight[0, 0] * (1 + s[i, :, 0])[None, :, None, None]
            bias = layer.bias[0, 0] * (1 + f[i, 0, 0])
            ref = F.conv2d(x[i : i + 1], weight, bias)
            assert torch.allclose(out[i : i + 1], ref, atol=1e-4, rtol=1e-5)


def test_tadaconv_starts_from_its_own_descriptor(random_model: MTTrack) -> None:
    layer = random_model.backbone.temporalconv1
    x = torch.rand(1, layer.in_channels, 8, 8)
    with torch.no_grad():
        first, state = layer.step(x, None)
        d = x.mean(dim=(2, 3))[:, :, None]
        again, _ = layer.step(x, torch.cat([d, d], dim=2))
    assert torch.equal(state, torch.cat([d, d], dim=2))
    assert torch.allclose(first, again)


def test_depthwise_correlation_equals_grouped_conv() -> None:
    from mtt_export.correlation import depthwise_correlation

    gen = torch.Generator().manual_seed(7)
    search = torch.randn(3, 8, 26, 26, generator=gen)
    kernel = torch.randn(3, 8, 6, 6, generator=gen)
    # TCTrack's form: one grouped conv with N*C groups.
    ref = F.conv2d(search.reshape(1, 24, 26, 26), kernel.reshape(24, 1, 6, 6), groups=24)
    got = depthwise_correlation(search, kernel)
    assert torch.allclose(got, ref.reshape(3, 8, 21, 21), atol=1e-4)


def test_region_of_interest_at_the_crop_centre_is_the_centre_slice(random_model) -> None:
    feature = torch.randn(2, 256, 26, 26)
    window = random_model.roi(feature, torch.full((2, 2), 143.0))
    # grid_sample works in normalised coordinates, so "exactly" is up to float rounding.
    assert torch.allclose(window, feature[:, :, 10:16, 10:16], atol=1e-5)


def test_region_of_interest_matches_the_runtime(random_model) -> None:
    import numpy as np

    from mtt_export.model import tracking_constants
    from mtt_runtime.memory import roi_windows

    gen = np.random.default_rng(8)
    feature = gen.standard_normal((4, 256, 26, 26)).astype(np.float32)
    centers = gen.uniform(-40, 330, size=(4, 2))  # some far outside the map
    ref = random_model.roi(torch.from_numpy(feature), torch.from_numpy(centers).float())
    got = roi_windows(feature, centers, tracking_constants(random_model))
    # grid_sample's float32 normalised coordinates limit it to ~1e-6 of the feature's scale.
    assert np.abs(got - ref.numpy()).max() < 1e-5 * np.abs(feature).max()


def test_memory_push_pops_the_oldest_only_where_updated() -> None:
    memory = torch.arange(2 * 3 * 2, dtype=torch.float32).reshape(2, 3, 2)
    new = torch.tensor([[100.0, 101.0], [200.0, 201.0]])
    out = push_memory(memory, new, torch.tensor([True, False]))
    assert out[0].tolist() == [[2.0, 3.0], [4.0, 5.0], [100.0, 101.0]]
    assert out[1].tolist() == memory[1].tolist()


def test_initial_memory_is_three_copies_of_the_centre_window(random_model) -> None:
    with torch.no_grad():
        t0, s1, s2, memory, previous, _ = random_model.embed_template(
            _crops(1, 127, 1), _crops(1, 287, 2)
        )
        feature0, _ = random_model.backbone.step(_crops(1, 287, 2), None)
    window = feature0[:, :, 10:16, 10:16]
    assert torch.allclose(previous, window, atol=1e-6)
    for k in range(3):
        assert torch.allclose(memory[:, k], window.mean(dim=(2, 3)), atol=1e-6)


def test_fresh_model_starts_with_beta_zero_and_identity_calibration(fresh_model) -> None:
    assert fresh_model.grader.mtf.beta.item() == 0.0
    for layer in (fresh_model.backbone.temporalconv1, fresh_model.backbone.temporalconv2):
        assert layer.temporalconv.weight.abs().max().item() == 0.0
        assert layer.fc.weight.abs().max().item() == 0.0
