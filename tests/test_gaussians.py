import torch

from gs4.gaussians import Gaussians, GaussianMap


def _make(n, c=4, f=5, frame=0):
    g = torch.Generator().manual_seed(n + frame)
    return Gaussians(
        means=torch.randn(n, 3, generator=g),
        log_scales=torch.randn(n, 3, generator=g),
        quats=torch.randn(n, 4, generator=g),
        opacity_logits=torch.randn(n, generator=g),
        colors=torch.rand(n, 3, generator=g),
        sem_logits=torch.randn(n, c, generator=g),
        features=torch.randn(n, f, generator=g),
        refine_count=torch.zeros(n, dtype=torch.int64),
        frame_id=torch.full((n,), frame, dtype=torch.int64),
    )


def test_map_append_grows_amortised_and_keeps_content():
    m = GaussianMap(num_classes=4, feature_dim=5, capacity=8)
    parts = [_make(n, frame=i) for i, n in enumerate([5, 7, 30, 1])]
    reallocations = 0
    last_cap = m.capacity
    for p in parts:
        m.append(p)
        if m.capacity != last_cap:
            reallocations += 1
            last_cap = m.capacity
    assert len(m) == 43
    assert reallocations <= 3  # doubling: 8 -> 16 -> 64
    torch.testing.assert_close(m.view().means, torch.cat([p.means for p in parts]))
    torch.testing.assert_close(m.view().frame_id, torch.cat([p.frame_id for p in parts]))


def test_map_update_keep_and_view_is_not_a_copy():
    m = GaussianMap(num_classes=4, feature_dim=5)
    m.append(_make(10))
    v = m.view()
    v.colors[0] = 0.25
    assert float(m.view().colors[0, 0]) == 0.25
    idx = torch.tensor([1, 3])
    new = _make(2, frame=9)
    m.update(idx, new)
    torch.testing.assert_close(m.view().means[idx], new.means)
    keep = torch.ones(10, dtype=torch.bool)
    keep[[0, 3]] = False
    before = m.view().means[keep].clone()
    m.keep(keep)
    assert len(m) == 8
    torch.testing.assert_close(m.view().means, before)


def test_measured_defaults_to_true_and_follows_every_row_operation():
    g = _make(6)
    assert g.measured.dtype == torch.bool and bool(g.measured.all())
    flagged = Gaussians(**{**g.__dict__, "measured": torch.tensor([True, False, True, False, False, True])})
    m = GaussianMap(num_classes=4, feature_dim=5, capacity=4)
    m.append(_make(3, frame=1))
    m.append(flagged)  # grows the storage
    assert m.view().measured.tolist() == [True] * 3 + flagged.measured.tolist()
    m.update(torch.tensor([0]), flagged.select(torch.tensor([1])))
    assert m.view().measured.tolist()[:3] == [False, True, True]
    keep = torch.tensor([True, True, False, True, True, True, False, True, True])
    expected = m.view().measured[keep].tolist()
    m.keep(keep)
    assert m.view().measured.tolist() == expected
    assert Gaussians.cat([flagged, g]).measured.tolist() == flagged.measured.tolist() + [True] * 6
    try:
        Gaussians(**{**g.__dict__, "measured": torch.ones(6)})
    except ValueError as e:
        assert "measured" in str(e) and "bool" in str(e)
    else:
        raise AssertionError("a float measured field was accepted")


def test_gaussians_shape_checks():
    g = _make(3)
    try:
        Gaussians(**{**g.__dict__, "quats": torch.zeros(3, 3)})
    except ValueError as e:
        assert "quats" in str(e)
    else:
        raise AssertionError("bad quats shape accepted")
    assert len(Gaussians.cat([g, g])) == 6
    assert torch.all(g.opacities > 0) and torch.all(g.scales > 0)


def test_map_update_accepts_views_of_its_own_storage():
    import dataclasses

    m = GaussianMap(num_classes=4, feature_dim=5)
    m.append(_make(6))
    g = m.view()
    idx = torch.arange(6)
    new_means = g.means.clone() + 1.0
    m.update(idx, dataclasses.replace(g, means=new_means))  # other fields are views of the storage
    torch.testing.assert_close(m.view().means, new_means)
