"""The completion network: sizes, shapes, prior handling, CSPN properties, checkpoints."""

from __future__ import annotations

import math

import pytest
import torch

from dtofsim.model import CONFIGS, ModelConfig, build, count_parameters
from dtofsim.model.checkpoint import load_checkpoint, load_model, save_checkpoint
from dtofsim.model.cspn import CSPNRefine, affinity_channels, propagate
from dtofsim.model.loss import range_mask, silog_loss
from dtofsim.model.net import prior_channels

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _inputs(h=37, w=50, b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(b, 3, h, w, generator=g)
    sparse = torch.zeros(b, 1, h, w)
    sparse[:, :, 3::8, 4::9] = 1.0 + 3.0 * torch.rand(b, 1, len(range(3, h, 8)), len(range(4, w, 9)), generator=g)
    inv = 0.2 + torch.rand(b, 1, h, w, generator=g)
    return rgb, sparse, inv


def test_small_is_within_paper_size():
    # Ours-S: <= 6 M learnable parameters (MDE excluded; the prior is an input here)
    n = count_parameters(build("small"))
    assert n <= 6_000_000
    assert count_parameters(build("tiny")) < n < count_parameters(build("large"))


@pytest.mark.parametrize("use_prior", [True, False])
def test_forward_shapes_and_range_at_odd_size(use_prior):
    torch.manual_seed(0)
    model = build("tiny", use_prior=use_prior, head="bins").eval()
    rgb, sparse, inv = _inputs()
    with torch.no_grad():
        out = model(rgb, sparse, inv if use_prior else None)
    assert out["depth"].shape == (2, 1, 37, 50)
    assert out["depth_half"].shape[-2:] == (19, 25)
    d = out["depth"]
    assert torch.isfinite(d).all() and d.min() >= 1e-3 and d.max() <= 10.0
    c = out["bin_centres"]
    assert c.shape == (2, CONFIGS["tiny"].n_bins)
    assert (c.diff(dim=1) > 0).all() and c.min() > 0 and c.max() < 10


@pytest.mark.parametrize("use_prior", [True, False])
def test_residual_head_shapes_and_untrained_output_is_its_base(use_prior):
    torch.manual_seed(0)
    model = build("tiny", use_prior=use_prior)
    assert model.cfg.head == "residual"
    rgb, sparse, inv = _inputs()
    out = model.eval()(rgb, sparse, inv if use_prior else None)
    assert out["depth"].shape == out["depth_base"].shape == (2, 1, 37, 50)
    assert out["correction_half"].shape[-2:] == (19, 25)
    # the correction conv starts at zero: an untrained model returns the parameter-free base
    assert torch.equal(out["depth"], out["depth_base"].clamp(1e-3, 10.0))
    d = out["depth"]
    assert torch.isfinite(d).all() and d.min() >= 1e-3 and d.max() <= 10.0
    # ... and the whole network receives gradient once the correction conv has moved
    with torch.no_grad():
        model.residual.weight.normal_(0, 0.1)
    model.train()(rgb, sparse, inv if use_prior else None)["depth"].log().mean().backward()
    assert model.rgb_encoder.levels[0][0][0].weight.grad.abs().sum() > 0
    assert model.depth_encoder.sparse0.wide.weight.grad.abs().sum() > 0


def test_residual_head_base_recovers_an_affine_prior_exactly():
    # exact points and an exact affine inverse-depth prior: the base is the GT itself
    g = torch.Generator().manual_seed(4)
    depth = 1.0 + 4.0 * torch.rand(1, 1, 40, 60, generator=g)
    sparse = torch.zeros_like(depth)
    sparse[..., 2::6, 3::7] = depth[..., 2::6, 3::7]
    inv = 0.3 / depth + 0.05
    out = build("tiny").eval()(torch.rand(1, 3, 40, 60, generator=g), sparse, inv)
    assert torch.allclose(out["depth"], depth, rtol=1e-4)


def test_checkpoint_of_the_first_implementation_loads_as_bins():
    cfg = build("tiny", head="bins").cfg.to_dict()
    del cfg["head"], cfg["align_sigma_spacing"], cfg["align_iters"]  # as the first version wrote them
    old = ModelConfig.from_dict(cfg)
    assert old.head == "bins"
    assert set(build(old).state_dict()) == set(build("tiny", head="bins").state_dict())
    with pytest.raises(ValueError, match="head"):
        build("tiny", head="unet")


def test_prior_model_requires_prior_and_no_prior_ignores_it():
    rgb, sparse, inv = _inputs()
    with pytest.raises(ValueError, match="mde_inv is None"):
        build("tiny")(rgb, sparse, None)
    torch.manual_seed(1)
    m = build("tiny", use_prior=False).eval()
    with torch.no_grad():
        a = m(rgb, sparse)["depth"]
        b = m(rgb, sparse, inv)["depth"]
    assert torch.equal(a, b)


def test_output_depends_on_sparse_and_prior():
    torch.manual_seed(2)
    m = build("tiny").eval()
    rgb, sparse, inv = _inputs()
    with torch.no_grad():
        base = m(rgb, sparse, inv)["depth"]
        assert not torch.allclose(base, m(rgb, sparse * 2, inv)["depth"])
        assert not torch.allclose(base, m(rgb, sparse, inv.flip(-1))["depth"])


def test_prior_channels_normalised():
    inv = torch.tensor([[[[0.5, 1.0], [2.0, 4.0]]]])
    p = prior_channels(inv)
    assert p.shape == (1, 2, 2, 2)
    assert torch.allclose(p[0, 0], torch.tensor([[0.0, 0.5 / 3.5], [1.5 / 3.5, 1.0]]))
    # D_rel = 1 / D_inv, min-max normalised: the order reverses
    assert p[0, 1, 0, 0] == 1.0 and p[0, 1, 1, 1] == 0.0
    # an affine change of the MDE's scale leaves D_inv unchanged
    assert torch.allclose(prior_channels(3 * inv)[0, 0], p[0, 0])


def test_cspn_preserves_constant_and_mixes_neighbours():
    g = torch.Generator().manual_seed(0)
    d0 = torch.full((1, 1, 9, 11), 2.5)
    for k in (3, 5, 7):
        aff = torch.randn(1, k * k - 1, 9, 11, generator=g)
        seq = propagate(d0, aff, k, 4)
        assert len(seq) == 5
        assert torch.allclose(seq[-1], d0, atol=1e-5)  # weights sum to 1: a constant is a fixed point
    spike = torch.zeros(1, 1, 9, 11)
    spike[0, 0, 4, 5] = 1.0
    out = propagate(spike, torch.ones(1, 8, 9, 11), 3, 1)[-1]
    # uniform positive affinity: each neighbour gets 1/8, the centre keeps 1 - 1 = 0
    assert out[0, 0, 4, 5] == pytest.approx(0.0, abs=1e-6)
    assert out[0, 0, 3, 4] == pytest.approx(1 / 8, rel=1e-5)
    assert out.sum() == pytest.approx(1.0, rel=1e-5)
    ref = CSPNRefine((3, 5, 7), 4)
    guide = torch.randn(1, affinity_channels((3, 5, 7)), 9, 11, generator=g)
    assert torch.allclose(ref(d0, guide), d0, atol=1e-5)


def test_silog_loss_and_range_mask():
    gt = torch.tensor([[[[1.0, 2.0, 5.0, 0.0]]]])
    mask = range_mask(gt, torch.tensor([4.0]))
    assert mask.tolist() == [[[[True, True, False, False]]]]
    # a global scale error costs only (1 - λ) of its variance: alpha * sqrt((1 - 0.85) g^2)
    loss = silog_loss(gt * 2, gt, mask)
    assert float(loss) == pytest.approx(10 * (0.15 * math.log(2.0) ** 2) ** 0.5, rel=1e-5)
    with pytest.raises(ValueError, match="no pixel"):
        silog_loss(gt, gt, torch.zeros_like(mask))


def test_checkpoint_roundtrip(tmp_path):
    torch.manual_seed(3)
    m = build("tiny").eval()
    path = save_checkpoint(tmp_path / "c.pt", {"model_config": m.cfg.to_dict(), "model": m.state_dict(), "step": 5})
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]  # no temporary left behind
    m2, state = load_model(path)
    rgb, sparse, inv = _inputs()
    with torch.no_grad():
        assert torch.equal(m(rgb, sparse, inv)["depth"], m2(rgb, sparse, inv)["depth"])
    assert state["step"] == 5 and m2.cfg == m.cfg
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="bad.pt"):
        load_checkpoint(tmp_path / "bad.pt")
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")


def test_unknown_config_names_choices():
    with pytest.raises(ValueError, match="unknown name 'huge'"):
        build("huge")
    with pytest.raises(ValueError, match="cspn_iters"):
        build("tiny", cspn_iters=3)


def test_affine_fit_resists_outliers_and_degenerate_inputs():
    from dtofsim.model.align import FALLBACK_DEPTH_M, fit_inverse_affine

    g = torch.Generator().manual_seed(5)
    depth = 1.0 + 4.0 * torch.rand(1, 1, 30, 40, generator=g)
    inv = 0.5 / depth + 0.1
    sparse = torch.zeros_like(depth)
    sparse[..., ::3, ::4] = depth[..., ::3, ::4]
    bad = sparse.clone()
    bad[..., ::9, ::8] *= 2.5  # multipath-like returns, far too long, on ~1/6 of the points
    aligned, weight = fit_inverse_affine(bad, inv)
    assert torch.allclose(1.0 / aligned, depth, rtol=5e-3)  # the Huber re-weighting ignores them
    assert weight[..., ::9, ::8].max() < 0.05 and weight[..., 3::9, ::8].min() > 0.99
    plain, _ = fit_inverse_affine(bad, inv, iters=0)  # plain least squares is pulled off
    assert ((1.0 / plain - depth).abs() / depth).max() > 0.05
    # one point: a scale through the origin; no point: the median prior pixel at FALLBACK_DEPTH_M
    one = torch.zeros_like(depth)
    one[0, 0, 5, 5] = 2.0
    a1, _ = fit_inverse_affine(one, inv)
    assert float(1.0 / a1[0, 0, 5, 5]) == pytest.approx(2.0, rel=1e-5)
    a0, _ = fit_inverse_affine(torch.zeros_like(depth), inv)
    assert float(torch.median(1.0 / a0)) == pytest.approx(FALLBACK_DEPTH_M, rel=1e-3)


def test_normalized_fill_is_exact_for_constants_and_reports_density():
    from dtofsim.model.align import normalized_fill

    mask = torch.zeros(2, 1, 48, 64)
    mask[:, :, 2::4, 2::4] = 1.0
    mask[1, :, :, 32:] = 0.0  # second image: no point in its right half
    values = 0.7 * mask
    fill, density = normalized_fill(values, mask, torch.tensor([8.0, 8.0]))
    assert fill[0].sub(0.7).abs().max() < 5e-3  # a constant stays constant (to the edge shrinkage)
    assert fill[0, :, 8:-8, 8:-8].sub(0.7).abs().max() < 1e-3
    assert density[0, 0, 16:-16, 16:-16].sub(1.0).abs().max() < 0.05  # ~1 inside a regular grid
    # far from every point the fill shrinks to shrink_to (0 here) and the density to ~0
    assert float(fill[1, 0, 24, -1]) < 0.1 and float(density[1, 0, 24, -1]) < 0.01
    assert float(fill[1, 0, 24, 10]) == pytest.approx(0.7, abs=1e-3)
