"""The beam model: closed-form overlaps against numerical integration and the textbook losses, the landscapes of
higher-order modes, the coupling that two mirrors imply, and its settings."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.polynomial import hermite as herm

from fibercouple.config import load_config
from fibercouple.env import make_env
from fibercouple.errors import ConfigError
from fibercouple.optics.beam import BeamCoupling, BeamGeometry, hermite_overlaps, laguerre_as_hermite

LAMBDA = 1064e-9
K = 2 * math.pi / LAMBDA
W_FIBER = 3.1e-6
MATCHED = complex(0.0, math.pi * W_FIBER**2 / LAMBDA)  # the fiber's own mode, waist at the face
PAPER_WIDTHS = np.array([11994.0, 19145.0, 12769.0, 17885.0])


def _numerical(m: int, q: complex, offset: float, tilt: float) -> complex:
    x = np.linspace(-80e-6, 80e-6, 160_001)
    inv_q = 1 / q
    w = math.sqrt(-2 / (K * inv_q.imag))
    gouy = math.atan2(q.real, q.imag)
    fiber = (2 / math.pi) ** 0.25 / math.sqrt(W_FIBER) * np.exp(-(x**2) / W_FIBER**2)
    y = x - offset
    beam = (
        (2 / math.pi) ** 0.25
        / math.sqrt(2**m * math.factorial(m) * w)
        * herm.hermval(math.sqrt(2) * y / w, [0] * m + [1])
        * np.exp(-0.5j * K * inv_q * y**2 + 1j * (m + 0.5) * gouy + 1j * K * tilt * x)
    )
    return complex(np.trapezoid(fiber * beam, x))


@pytest.mark.parametrize("q", [MATCHED, complex(25e-6, math.pi * (4.2e-6) ** 2 / LAMBDA)])
@pytest.mark.parametrize(("offset", "tilt"), [(0.0, 0.0), (2.1e-6, 0.0), (0.0, 0.04), (-1.3e-6, 0.025)])
def test_the_closed_form_overlaps_match_a_numerical_integration(q: complex, offset: float, tilt: float) -> None:
    closed = hermite_overlaps(4, q, W_FIBER, K, np.array(offset), np.array(tilt))
    for m in range(5):
        assert closed[m] == pytest.approx(_numerical(m, q, offset, tilt), abs=1e-7)


def test_the_textbook_losses_of_matched_gaussians() -> None:
    offsets = np.array([0.0, 1e-6, 3.1e-6, 5e-6])
    loss = np.abs(hermite_overlaps(0, MATCHED, W_FIBER, K, offsets, np.zeros(4))[:, 0]) ** 2
    assert loss == pytest.approx(np.exp(-(offsets**2) / W_FIBER**2))  # offset only
    tilts = np.array([0.0, 0.02, 0.05])
    loss = np.abs(hermite_overlaps(0, MATCHED, W_FIBER, K, np.zeros(3), tilts)[:, 0]) ** 2
    assert loss == pytest.approx(np.exp(-((math.pi * W_FIBER * tilts / LAMBDA) ** 2)))  # tilt only
    for w in (2e-6, 4.5e-6):  # waist mismatch, both waists at the face
        q = complex(0.0, math.pi * w**2 / LAMBDA)
        loss = abs(hermite_overlaps(0, q, W_FIBER, K, np.array(0.0), np.array(0.0))[0]) ** 2
        assert loss == pytest.approx(2 * w * W_FIBER / (w**2 + W_FIBER**2))


def _matched_coupling(modes: dict[tuple[int, int], complex]) -> BeamCoupling:
    # The lens' focus matches the fiber: a collimated waist at the lens, w0 = λf/(π w_fiber).
    focal = 11e-3
    geometry = BeamGeometry(waist_m=LAMBDA * focal / (math.pi * W_FIBER), waist_before_mirror1_m=-0.3, focal_m=focal)
    return BeamCoupling(1.0, np.zeros(4), np.full(4, 5e-9), geometry, modes)


def _counters_for(coupling: BeamCoupling, at_fiber: list[float]) -> np.ndarray:
    """The counters that put the beam at (Δx, Δy, tx, ty) on the fiber face."""
    return np.linalg.solve(coupling._to_fiber, np.asarray(at_fiber)) + coupling.centre_steps


def test_a_tem00_beam_peaks_on_axis_and_an_hg10_beam_on_the_coherent_state_ring() -> None:
    tem00 = _matched_coupling({(0, 0): 1.0})
    assert float(tem00.efficiency(np.zeros(4))) == pytest.approx(1.0, abs=1e-5)  # matched but for the lens
    assert np.allclose(tem00.optimum_steps(), 0.0, atol=1.0)
    hg10 = _matched_coupling({(1, 0): 1.0})
    assert float(hg10.efficiency(np.zeros(4))) == pytest.approx(0.0, abs=1e-12)  # zero on axis
    # ⟨0|α⟩ for HG1 with α = Δ/w: |α|² e^{−|α|²}, largest (1/e) at Δ = ±w.
    for alpha in (0.5, 1.0, 1.5):
        on_ring = float(hg10.efficiency(_counters_for(hg10, [alpha * W_FIBER, 0.0, 0.0, 0.0])))
        assert on_ring == pytest.approx(alpha**2 * math.exp(-(alpha**2)), rel=1e-4)
    best = hg10.optimum_steps()
    # Two lobes, found by the search (within the lens's small focus shift: its waist is 73 nm before the face).
    assert float(hg10.efficiency(best)) == pytest.approx(math.exp(-1), rel=2e-3)


def test_a_donut_beam_is_dark_on_axis_and_the_same_all_round_its_ring() -> None:
    assert laguerre_as_hermite(0, 1) == pytest.approx({(1, 0): 2**-0.5, (0, 1): -1j * 2**-0.5})
    donut = _matched_coupling(laguerre_as_hermite(0, 1))
    assert float(donut.efficiency(np.zeros(4))) == pytest.approx(0.0, abs=1e-12)
    ring = [
        float(donut.efficiency(_counters_for(donut, [W_FIBER * math.cos(phi), W_FIBER * math.sin(phi), 0.0, 0.0])))
        for phi in np.linspace(0.0, 2 * math.pi, 7)
    ]
    assert ring == pytest.approx([math.exp(-1) / 2] * 7, rel=1e-4)
    assert max(ring) - min(ring) < 1e-9  # the same all round


def test_two_mirrors_couple_as_the_ray_optics_say_and_the_defaults_keep_the_paper_s_widths() -> None:
    coupling = load_config(None, ["testbed.model='beam'"]).testbed.coupling()
    assert isinstance(coupling, BeamCoupling)
    equivalent = coupling.equivalent_gaussian()
    assert equivalent.width_steps == pytest.approx(PAPER_WIDTHS, rel=1e-3)
    # For near-matched modes −ln η ≈ Δ²/w² + t²/θ² per plane (θ = λ/πw): H = 2 Tᵀ diag(…) T in steps.
    theta = LAMBDA / (math.pi * W_FIBER)
    t = coupling._to_fiber
    analytic = 2 * t.T @ np.diag([W_FIBER**-2] * 2 + [theta**-2] * 2) @ t
    d = 1 / np.sqrt(np.diag(analytic))
    assert equivalent.precision == pytest.approx(analytic * np.outer(d, d), abs=2e-3)
    assert equivalent.correlation[0, 2] < -0.99 and equivalent.correlation[0, 1] == pytest.approx(0.0, abs=1e-6)
    assert equivalent.amplitude == pytest.approx(0.92 * 0.9989, rel=1e-3)  # the small mode mismatch of the default


def test_the_env_runs_on_a_beam_testbed() -> None:
    modes = "testbed.beam={modes=[{hg=[0,0]}, {hg=[1,0], weight=[0.22, 0]}]}"
    env = make_env(load_config(None, ["testbed.model='beam'", modes]))
    _, info = env.reset(seed=0)
    env.action_space.seed(0)
    assert 0.0 <= info["power"] <= 0.92
    for _ in range(40):
        obs, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and 0.0 <= info["power"] <= 0.92
        if terminated or truncated:
            _, info = env.reset()


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        (
            [
                "testbed.model='beam'",
                "testbed.axis_names=['a', 'b']",
                "testbed.centre_steps=[0, 0]",
                "testbed.width_steps=[1, 1]",
                "reset.neutral_steps=[0, 0]",
            ],
            "it needs 4 axes",
        ),
        (
            ["testbed.model='beam'", "testbed.precision=[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]"],
            "leave testbed.precision unset",
        ),
        (["testbed.beam={focal_mm=11}"], "set that too"),
        (["testbed.model='beam'", "testbed.beam={tilt_per_step_nrad=[1, 0, 1, 1]}"], "expected 4 non-zero tilts"),
        (["testbed.model='beam'", "testbed.beam={modes=[{hg=[0,0], lg=[0,1]}]}"], "either hg = [m, n] or lg"),
        (["testbed.model='beam'", "testbed.beam={modes=[{hg=[9,0]}]}"], "expected orders 0 to 8"),
        (["testbed.model='beam'", "testbed.beam={modes=[{hg=[0,0], weight=[0,0]}]}"], "carries no light"),
        (["testbed.model='beam'", "testbed.beam={focal_mm=-3}"], "focal_mm"),
    ],
)
def test_bad_beam_settings_are_refused_with_the_setting(settings: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_config(None, settings)


def test_a_randomised_beam_testbed_draws_its_widths_and_keeps_its_optics() -> None:
    from fibercouple.bench import make_virtual_bench

    cfg = load_config(
        None, ["testbed.model='beam'", "testbed.randomize={width_scale=[0.5, 2.0], amplitude=[0.9, 0.95]}"]
    )
    bench = make_virtual_bench(cfg, np.random.default_rng(0))
    randomizer = bench.randomizer
    assert randomizer is not None
    draw = randomizer.draw(np.random.default_rng(1))
    coupling = randomizer.coupling(draw)
    assert isinstance(coupling, BeamCoupling) and coupling.geometry == randomizer.base.geometry
    assert coupling.equivalent_gaussian().width_steps == pytest.approx(draw.width_steps, rel=1e-3)
    assert float(coupling.efficiency(coupling.centre_steps)) == pytest.approx(draw.amplitude * 0.9988, rel=1e-3)
    env = make_env(cfg)
    powers = []
    for seed in range(3):
        _, info = env.reset(seed=seed)
        powers.append(info["testbed"]["amplitude"])
    assert len(set(powers)) == 3  # a testbed drawn for every episode
    with pytest.raises(ConfigError, match=r"the beam model's follows from its optics"):
        load_config(None, ["testbed.model='beam'", "testbed.randomize={rho=[0.0, 0.5]}"])


def test_a_randomised_beam_testbed_draws_its_focus_and_crosstalk_and_a_gaussian_one_refuses_the_focus() -> None:
    from fibercouple.bench import make_virtual_bench

    cfg = load_config(
        None, ["testbed.model='beam'", "testbed.randomize={focus_error_um=[-20.0, 20.0], crosstalk=[0.0, 0.1]}"]
    )
    randomizer = make_virtual_bench(cfg, np.random.default_rng(0)).randomizer
    assert randomizer is not None
    draw = randomizer.draw(np.random.default_rng(3))
    assert draw.focus_error_m is not None and -20e-6 <= draw.focus_error_m <= 20e-6
    assert draw.crosstalk is not None and 0.0 <= draw.crosstalk <= 0.1
    coupling = randomizer.coupling(draw)
    assert isinstance(coupling, BeamCoupling)
    assert coupling.geometry.focus_error_m == draw.focus_error_m and coupling.crosstalk == draw.crosstalk
    defocused = float(coupling.efficiency(coupling.optimum_steps()))
    assert defocused < float(randomizer.base.efficiency(randomizer.base.optimum_steps()))  # a focus error costs light
    assert draw.as_info()["focus_error_um"] == pytest.approx(draw.focus_error_m * 1e6)
    with pytest.raises(ConfigError, match=r"draws? the optics of testbed\.model='beam'"):
        load_config(None, ["testbed.randomize={focus_error_um=[-20.0, 20.0]}"])
    assert load_config(None, ["testbed.randomize={crosstalk=[0.0, 0.1]}"])  # a Gaussian table's cross-talk is Mᵀ Λ M


def test_a_randomised_beam_draws_its_waist_and_the_share_and_phase_of_its_higher_modes() -> None:
    from fibercouple.bench import make_virtual_bench

    example = Path(__file__).resolve().parents[3] / "examples" / "testbed-beam-hg10-5pct.toml"
    ranges = "testbed.randomize={waist_scale=[0.8, 1.25], mode_weight_scale=[0.0, 2.0], mode_phase_rad=[0.0, 3.0]}"
    cfg = load_config(example, [ranges])
    randomizer = make_virtual_bench(cfg, np.random.default_rng(0)).randomizer
    assert randomizer is not None
    base = randomizer.base
    assert isinstance(base, BeamCoupling)
    draws = [randomizer.draw(np.random.default_rng(seed)) for seed in range(20)]
    for draw in draws[:3]:
        coupling = randomizer.coupling(draw)
        assert isinstance(coupling, BeamCoupling)
        assert coupling.geometry.waist_m == pytest.approx(draw.waist_m)
        assert 0.8 * base.geometry.waist_m <= coupling.geometry.waist_m <= 1.25 * base.geometry.waist_m
        factor = draw.mode_weight_scale * np.exp(1j * draw.mode_phase_rad)
        assert coupling.modes[(0, 0)] == base.modes[(0, 0)]  # the fundamental keeps its weight
        assert coupling.modes[(1, 0)] == pytest.approx(base.modes[(1, 0)] * factor)
        info = draw.as_info()
        assert info["waist_um"] == pytest.approx(draw.waist_m * 1e6) and info["mode_phase_rad"] == draw.mode_phase_rad
    # A waist that does not match the fiber's mode costs light: the drawn peaks spread below the matched one.
    peaks = [float(randomizer.coupling(d).equivalent_gaussian().amplitude) for d in draws[:6]]
    assert len({round(p, 4) for p in peaks}) == 6
    # Without the beam keys the family draws as before, number for number.
    plain = make_virtual_bench(load_config(example, ["testbed.randomize={width_scale=[0.9, 1.1]}"]), None).randomizer
    with_beam = make_virtual_bench(
        load_config(example, ["testbed.randomize={width_scale=[0.9, 1.1], waist_scale=[0.9, 1.1]}"]), None
    ).randomizer
    assert plain is not None and with_beam is not None
    a, b = plain.draw(np.random.default_rng(5)), with_beam.draw(np.random.default_rng(5))
    assert np.array_equal(a.width_steps, b.width_steps) and a.waist_m is None and b.waist_m is not None
    with pytest.raises(ConfigError, match=r"randomize\.waist_scale, \.mode_phase_rad draw the optics"):
        load_config(None, ["testbed.randomize={waist_scale=[0.9, 1.1], mode_phase_rad=[0.0, 1.0]}"])
    with pytest.raises(ConfigError, match=r"mode_weight_scale"):
        load_config(example, ["testbed.randomize={mode_weight_scale=[-1.0, 1.0]}"])
