"""Modules 101–110: golden values from the printed example, properties over random geometries,
saturation policies and anchoring. Expected values are derived here, never from the code."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hexlink.config import DecouplerConfig, PresetConfig, RotorConfig, VehicleConfig, load_config
from hexlink.core import decoupler as dc
from hexlink.core import geometry
from hexlink.core import saturation as sat
from hexlink.core.frames import DOF_INDEX, GRAVITY_M_S2
from hexlink.errors import GeometryError

ROOT = Path(__file__).resolve().parent.parent
PATENT_HEX = ROOT / "config" / "patent-hex.toml"
TILTED_HEX = ROOT / "config" / "tilted-hex.toml"

from patent_example import PRINTED_M_REL as PRINTED  # noqa: E402

# Hand-normalised null vectors of the printed example (rows orthogonal, so ξ_j ∝ a_j), with
# the errata of PATENT.md for ξ_1 and ξ_4, and the hand values of a_j·ξ̂_j = ‖a_j‖.
R12, R6 = math.sqrt(12.0), math.sqrt(6.0)
HAND_XI = np.array(
    [
        [1 / R12, 1 / R12, -2 / R12, 1 / R12, 1 / R12, -2 / R12],
        [-0.5, 0.5, 0, -0.5, 0.5, 0],
        [1 / R6] * 6,
        [1 / R12, -1 / R12, -2 / R12, -1 / R12, 1 / R12, 2 / R12],
        [0.5, 0.5, 0, -0.5, -0.5, 0],
        [1 / R6, -1 / R6, 1 / R6, -1 / R6, 1 / R6, -1 / R6],
    ]
)
HAND_A_DOT_XI = np.array([math.sqrt(3), 2, R6, math.sqrt(3), 2, R6])


def _same_up_to_sign(a: np.ndarray, b: np.ndarray, tol: float = 1e-12) -> bool:
    return bool(min(np.max(np.abs(a - b)), np.max(np.abs(a + b))) < tol)


# --------------------------------------------------------------------------------------------
# golden: the printed example (Map = printed M_rel, M_co = I)


def test_printed_example_rank_det_cond_orthogonal() -> None:
    Map = dc.mapping_matrix(dc.store_coefficients(np.ones(6)), dc.store_structure(PRINTED))
    np.testing.assert_array_equal(Map, PRINTED, err_msg="M_co = I leaves Map = M_rel")
    assert np.linalg.matrix_rank(Map) == 6, "printed Map has rank 6"
    assert abs(np.linalg.det(Map) - 72.0) < 1e-9, f"det of the printed Map is 72, got {np.linalg.det(Map)}"
    assert abs(np.linalg.cond(Map) - math.sqrt(2)) < 1e-12, f"cond is √2, got {np.linalg.cond(Map)}"
    G = Map @ Map.T
    assert np.allclose(G - np.diag(np.diag(G)), 0, atol=1e-12), f"rows mutually orthogonal:\n{G}"


def test_printed_example_null_vectors_and_gains() -> None:
    reduced = dc.reduce_map(PRINTED)
    assert len(reduced) == 6 and all(r.shape == (5, 6) for r in reduced), "six 5×6 reduced matrices"
    for j in range(6):
        np.testing.assert_array_equal(
            reduced[j], np.delete(PRINTED, j, 0), err_msg=f"Map'_{j + 1} = Map without row {j + 1}"
        )
        assert np.linalg.matrix_rank(reduced[j]) == 5, f"Map'_{j + 1} has rank 5"
        xi = dc.null_vector(reduced[j])
        xh, ad = dc.normalise_channel(xi, PRINTED[j], j)
        assert _same_up_to_sign(xh, HAND_XI[j]), f"ξ̂_{j + 1} = {xh} differs from hand value {HAND_XI[j]}"
        assert abs(ad - HAND_A_DOT_XI[j]) < 1e-12, f"a_{j + 1}·ξ̂_{j + 1} = {ad}, hand value {HAND_A_DOT_XI[j]}"


@pytest.mark.parametrize(
    "j, printed_xi",
    [(0, [1, 1, -0.5, 1, 1, -0.5]), (3, [1, -1, -0.5, -1, 1, 0.5])],
    ids=["xi_1", "xi_4"],
)
def test_printed_xi_is_an_erratum(j: int, printed_xi: list[float]) -> None:
    reduced = np.delete(PRINTED, j, 0)
    resid = reduced @ np.array(printed_xi)
    assert np.max(np.abs(resid)) > 1.0, f"the printed ξ_{j + 1} must NOT be in the null space of Map'_{j + 1}: {resid}"
    corrected = HAND_XI[j] * R12
    assert np.max(np.abs(reduced @ corrected)) < 1e-12, f"the corrected ξ_{j + 1} ∝ {corrected} is in the null space"


def test_printed_example_gains_decouple() -> None:
    # ΔU = e_1 · 3: K_1 = 3/√3, others 0; ΔΩ² = K_1 ξ̂_1 = (3/√3)(1,1,-2,1,1,-2)/√12 = (1,1,-2,1,1,-2)/2
    a = np.array(
        [dc.normalise_channel(dc.null_vector(r), PRINTED[j], j)[1] for j, r in enumerate(dc.reduce_map(PRINTED))]
    )
    xh = np.array(
        [dc.normalise_channel(dc.null_vector(r), PRINTED[j], j)[0] for j, r in enumerate(dc.reduce_map(PRINTED))]
    )
    k = dc.channel_gains(np.array([3.0, 0, 0, 0, 0, 0]), a)
    dw2 = dc.superpose(k, xh)
    assert _same_up_to_sign(dw2, np.array([1, 1, -2, 1, 1, -2]) / 2), f"hand ΔΩ² for ΔU_x = 3: {dw2}"
    assert abs(abs(k[0]) - math.sqrt(3)) < 1e-12 and np.all(k[1:] == 0), f"K = {k}"


# --------------------------------------------------------------------------------------------
# refusals


def test_flat_untilted_hexarotor_is_refused_naming_reduced_matrix() -> None:
    v = VehicleConfig(preset=PresetConfig(tilt_deg=0.0))
    with pytest.raises(GeometryError) as ei:
        dc.build_decoupler(v, DecouplerConfig())
    assert ei.value.field.startswith("decoupler.Map'_"), f"must name the reduced matrix, got {ei.value.field!r}"
    assert "rank" in ei.value.problem, f"problem should state the rank: {ei.value.problem}"


def test_reduce_map_names_the_failing_reduced_matrix() -> None:
    M = np.eye(6)
    M[5] = M[4]  # yaw row = roll row: deleting any other row leaves a repeated row
    with pytest.raises(GeometryError) as ei:
        dc.reduce_map(M)
    assert ei.value.field == "decoupler.Map'_1 (x)", f"first rank-deficient reduced matrix: {ei.value.field}"


def test_rank5_map_with_full_rank_reductions_is_refused() -> None:
    # six generic rows in a 5-D space: every Map'_j has rank 5 but Map is singular (a_j·ξ̂_j = 0)
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 5)) @ rng.normal(size=(5, 6))
    with pytest.raises(GeometryError, match="singular"):
        dc.normalise_channel(dc.null_vector(dc.reduce_map(A)[0]), A[0], 0)


def test_cannot_hover_is_refused() -> None:
    v = VehicleConfig(preset=PresetConfig(), mass_kg=50.0)
    with pytest.raises(GeometryError, match="cannot hover") as ei:
        dc.build_decoupler(v, DecouplerConfig())
    assert ei.value.field == "vehicle.omega_max_rad_s", f"field: {ei.value.field}"


def test_given_source_uses_given_matrices_and_warns() -> None:
    frd = PRINTED.copy()
    frd[1:3] *= -1
    dec = DecouplerConfig(source="given", m_rel=tuple(map(tuple, frd)), m_co=(1e-5, 1e-5, 1e-5, 1e-5, 0.5, 1e-5))
    m = dc.build_decoupler(VehicleConfig(preset=PresetConfig()), dec)
    np.testing.assert_allclose(
        m.Map, np.diag([1e-5, 1e-5, 1e-5, 1e-5, 0.5, 1e-5]) @ frd, rtol=1e-15, err_msg="Map = M_co·M_rel"
    )
    assert len(m.warnings) == 1 and "m_co[4]" in m.warnings[0], f"one warning for k_55 = 0.5: {m.warnings}"
    # hover: z row all -1e-5, so each rotor carries m g / 6: Ω² = m g / (6e-5)
    np.testing.assert_allclose(
        m.omega2_hover, 2.0 * GRAVITY_M_S2 / 6e-5, rtol=1e-12, err_msg="hover with the given Map"
    )


# --------------------------------------------------------------------------------------------
# random full-rank geometries


@st.composite
def geometries(draw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    f = st.floats
    arms = draw(st.lists(f(0.12, 0.6), min_size=6, max_size=6))
    jitter = draw(st.lists(f(-20.0, 20.0), min_size=6, max_size=6))
    tilts = draw(st.lists(f(5.0, 45.0), min_size=6, max_size=6))
    leans = draw(st.lists(f(-180.0, 180.0), min_size=6, max_size=6))
    spins = draw(st.lists(st.sampled_from([1.0, -1.0]), min_size=6, max_size=6))
    z = draw(f(-0.1, 0.1))
    pos, axes = [], []
    for i in range(6):
        az = math.radians(60.0 * i + jitter[i])
        pos.append((arms[i] * math.cos(az), arms[i] * math.sin(az), z))
        t, l = math.radians(tilts[i]), math.radians(leans[i])
        axes.append((math.sin(t) * math.cos(l), math.sin(t) * math.sin(l), -math.cos(t)))
    return np.array(pos), np.array(axes), np.array(spins)


def _channels(Map: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    xh, ad = np.empty((6, 6)), np.empty(6)
    for j, r in enumerate(dc.reduce_map(Map)):
        xh[j], ad[j] = dc.normalise_channel(dc.null_vector(r), Map[j], j)
    return xh, ad


def _well_conditioned(B: np.ndarray) -> bool:
    """Filter for the random geometries: every row non-zero and the row-normalised B well conditioned."""
    scale = np.max(np.abs(B), axis=1)
    if np.any(scale < 1e-9 * scale.max()):
        return False
    return bool(np.linalg.cond(B / scale[:, None]) < 100.0)


_prop = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])


@_prop
@given(geo=geometries(), du=st.lists(st.floats(-20.0, 20.0), min_size=6, max_size=6))
def test_superposition_equals_inverse_and_channels_decouple(geo, du) -> None:
    pos, axes, spins = geo
    B = geometry.effectiveness_from_arrays(pos, axes, spins, 8.5e-6, 1.4e-7)
    assume(_well_conditioned(B))
    du = np.array(du)
    assume(np.linalg.norm(du) > 1e-3)
    xh, ad = _channels(B)
    k = dc.channel_gains(du, ad)
    dw2 = dc.superpose(k, xh)
    ref = np.linalg.solve(B, du)
    rel = np.linalg.norm(dw2 - ref) / np.linalg.norm(ref)
    # round-off: ~ eps·cond(B) relative for either solution (cond of B itself, whose rows mix N
    # and N·m; the filter bounds only the row-normalised one), times the cancellation in the sum
    # Σ K_j ξ̂_j (its terms' size over the result's); measured ≤ 0.05 of that product over 4,000
    # targeted examples, so 1e3 of it (or 1e-9) still fails any real error by orders of magnitude
    eps = np.finfo(float).eps
    roundoff = 1e3 * eps * np.linalg.cond(B)
    cancellation = float(np.sum(np.abs(k)[:, None] * np.abs(xh)) / np.linalg.norm(ref))
    rel_tol = max(1e-9, roundoff * cancellation)
    assert rel < rel_tol, f"Σ K_j ξ̂_j differs from Map⁻¹ΔU by {rel:.2e} relative (bound {rel_tol:.1e})"
    scale = np.linalg.norm(B, axis=1)
    for j in range(6):
        step = k[j] * xh[j]
        inc = B @ step
        want = np.zeros(6)
        want[j] = du[j]
        # relative to this channel's demand (ξ̂_j itself carries the eps·cond(B) round-off), plus
        # the round-off of the product B·(K_j ξ̂_j) (a tiny ΔU_j has a tiny relative bound but
        # the same absolute round-off)
        tol = max(1e-10, roundoff) * abs(du[j]) * scale / abs(ad[j]) + 16.0 * eps * (np.abs(B) @ np.abs(step)) + 1e-300
        assert np.all(np.abs(inc - want) <= tol), f"channel {j + 1} increment leaks into other DOFs: {inc - want}"


def _model_for(pos, axes, spins, policy: str) -> dc.DecouplerModel | None:
    """A model for a random geometry with the mass chosen so hover sits at 40 % of Ω²_max."""
    rotors = tuple(
        RotorConfig(position_m=tuple(p), thrust_axis=tuple(a), spin="ccw" if s > 0 else "cw")
        for p, a, s in zip(pos, axes, spins)
    )
    v = VehicleConfig(rotors=rotors)
    B = geometry.effectiveness_matrix(v)
    w1 = np.linalg.solve(B, geometry.hover_wrench_at_tilt(1.0))
    if np.min(w1) <= 0:
        return None
    mass = 0.4 * v.omega_max_rad_s**2 / np.max(w1)
    if not (0.06 < mass < 500) or mass * np.min(w1) < 1.2 * v.omega_min_rad_s**2:
        return None
    v = VehicleConfig(rotors=rotors, mass_kg=mass)
    return dc.build_decoupler(v, DecouplerConfig(saturation=policy))


# --------------------------------------------------------------------------------------------
# ticks: increment form, anchoring


def _model(path: Path, policy: str = "prioritized") -> dc.DecouplerModel:
    cfg = load_config(path)
    return dc.build_decoupler(cfg.vehicle, cfg.decoupler.model_copy(update={"saturation": policy}))


def _absolute(m: dc.DecouplerModel, u: np.ndarray) -> np.ndarray:
    return np.asarray(m.omega2_hover) + np.linalg.solve(m.Map, u - m.u_hover)


def test_initial_state_is_hover_and_hover_demand_keeps_it() -> None:
    m = _model(PATENT_HEX)
    s = dc.initial_state(m)
    hand = math.sqrt(2.0 * GRAVITY_M_S2 / (6 * 8.5e-6 * math.cos(math.radians(20.0))))
    s2, out = dc.decoupler_step(m, s, np.array(m.u_hover))
    np.testing.assert_allclose(out.omega_rad_s, hand, rtol=1e-12, err_msg="hover demand gives the hand hover speed")
    assert not out.saturated and np.all(out.channel_scale == 1.0), "hover is unsaturated"
    np.testing.assert_allclose(s.omega2, hand**2, rtol=1e-12, err_msg="state starts at the hover anchor")


@pytest.mark.parametrize("policy", ["clip", "prioritized"])
@pytest.mark.parametrize("path", [PATENT_HEX, TILTED_HEX], ids=["patent-hex", "tilted-hex"])
def test_increment_form_equals_absolute_form_over_many_ticks(path: Path, policy: str) -> None:
    m = _model(path, policy)
    rng = np.random.default_rng(7)
    s = dc.initial_state(m)
    u = np.array(m.u_hover)
    amp = np.array([0.05, 0.05, 0.1, 0.01, 0.01, 0.002])
    for t in range(2000):
        u = u + rng.normal(size=6) * amp
        u = m.u_hover + np.clip(u - m.u_hover, -30 * amp, 30 * amp)  # stay well inside
        s, out = dc.decoupler_step(m, s, u)
        assert not out.saturated, f"tick {t}: demand meant to be attainable saturated"
        ref = _absolute(m, u)
        err = np.max(np.abs(out.omega2 - ref)) / m.omega2_max
        assert err < 1e-12, f"tick {t}: increment form drifted from the absolute form by {err:.2e} of Ω²_max"
        np.testing.assert_allclose(out.u_achieved, u, rtol=0, atol=1e-9, err_msg=f"tick {t}: wrench delivered")


@pytest.mark.parametrize("policy", ["clip", "prioritized"])
def test_reanchors_exactly_after_saturated_excursion(policy: str) -> None:
    m = _model(PATENT_HEX, policy)
    s = dc.initial_state(m)
    inside = m.u_hover + np.array([0.5, -0.3, -2.0, 0.1, -0.1, 0.02])
    s, _ = dc.decoupler_step(m, s, inside)
    far = m.u_hover + np.array([15.0, -9.0, -25.0, 3.0, -2.5, 0.6])
    n_sat = 0
    for t in range(20):
        s, out = dc.decoupler_step(m, s, far * (1 + 0.01 * t))
        n_sat += out.saturated
        assert np.all(np.isfinite(out.omega_rad_s)), "finite under saturation"
    assert n_sat == 20, "the excursion must saturate on every tick"
    back = m.u_hover + np.array([-0.4, 0.2, 1.0, -0.05, 0.05, -0.01])
    s, out = dc.decoupler_step(m, s, back)
    assert not out.saturated, "the return demand is attainable"
    np.testing.assert_allclose(
        out.omega2,
        _absolute(m, back),
        rtol=1e-12,
        err_msg="first tick back inside must equal Ω²_hover + Map⁻¹(U − U_hover)",
    )
    np.testing.assert_allclose(s.u_prev, back, atol=1e-9, err_msg="anchor U(t1) is the wrench commanded")


def test_measured_speed_source() -> None:
    m = _model(PATENT_HEX)
    s = dc.initial_state(m)
    s1, o1 = dc.decoupler_step(m, s, m.u_hover + 0.1, omega2_now=np.array(s.omega2))
    _, o2 = dc.decoupler_step(m, s, m.u_hover + 0.1)
    np.testing.assert_allclose(
        o1.omega2, o2.omega2, rtol=1e-14, err_msg="measured = last command gives the same result"
    )
    meas = np.array(s.omega2) * np.array([1.02, 0.98, 1.0, 1.01, 0.99, 1.0])
    du = np.array([0.2, -0.1, 0.3, 0.01, 0.02, 0.001])
    _, o3 = dc.decoupler_step(m, s, s.u_prev + du, omega2_now=meas)
    np.testing.assert_allclose(
        o3.omega2, meas + np.linalg.solve(m.Map, du), rtol=1e-12, err_msg="module 110 adds ΔΩ² to the measured Ω²"
    )


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_demand_rejected(bad: float) -> None:
    m = _model(PATENT_HEX)
    u = np.array(m.u_hover)
    u[3] = bad
    with pytest.raises(ValueError, match="finite"):
        dc.decoupler_step(m, dc.initial_state(m), u)
    with pytest.raises(ValueError, match="finite"):
        dc.decoupler_step(m, dc.initial_state(m), np.array(m.u_hover), omega2_now=np.full(6, bad))
    with pytest.raises(ValueError, match="shape"):
        dc.decoupler_step(m, dc.initial_state(m), np.zeros(5))


# --------------------------------------------------------------------------------------------
# saturation


def _fits(Map: np.ndarray, target: np.ndarray, lo: float, hi: float, margin: float) -> bool | None:
    """Independent feasibility of the unique Ω² with Map·Ω² = target: True inside the box by
    ``margin``·hi, False outside by that much, None in between (too close to call)."""
    w = np.linalg.solve(Map, target)
    m = margin * hi
    if np.all(w >= lo + m) and np.all(w <= hi - m):
        return True
    if np.any(w < lo - m) or np.any(w > hi + m):
        return False
    return None


def _check_tick(m: dc.DecouplerModel, u: np.ndarray, out: dc.DecouplerOutput, where: str) -> None:
    w = out.omega_rad_s
    for name in ("omega_rad_s", "omega2", "du", "k", "channel_scale", "u_achieved"):
        assert np.all(np.isfinite(getattr(out, name))), f"{where}: NaN/inf in output.{name}"
    assert np.all(w >= m.omega_min_rad_s) and np.all(w <= m.omega_max_rad_s), f"{where}: Ω outside the box: {w}"
    np.testing.assert_allclose(
        out.u_achieved, m.Map @ out.omega2, rtol=1e-12, atol=1e-15, err_msg=f"{where}: u_achieved"
    )
    lo, hi = m.omega2_min, m.omega2_max
    rng_j = np.diag(m.M_co) * hi
    if m.policy == "clip":
        ref = np.clip(_absolute(m, u), lo, hi)  # command mode: candidate = Map⁻¹U (anchored)
        np.testing.assert_allclose(out.omega2, ref, rtol=1e-9, atol=1e-9 * hi, err_msg=f"{where}: clip = clamp(Map⁻¹U)")
        return
    if not out.saturated:
        # the whole demand fits: delivered exactly, whatever the policy
        assert np.all(out.channel_scale == 1.0), f"{where}: unsaturated tick reports scaling {out.channel_scale}"
        err = np.abs(out.u_achieved - u) / rng_j
        assert np.all(err < 1e-9), f"{where}: unsaturated demand not delivered exactly: {err}"
        assert _fits(m.Map, u, lo, hi, 1e-9) is not False, f"{where}: infeasible demand reported as unsaturated"
        return
    assert _fits(m.Map, u, lo, hi, 1e-9) is not True, f"{where}: attainable demand reported as saturated"
    dev = u - m.u_hover
    scale = out.channel_scale
    assert np.all((scale >= 0) & (scale <= 1)), f"{where}: scale outside [0, 1]: {scale}"
    # one common factor per group: channel j delivers U_hover + α_g (U − U_hover)
    np.testing.assert_allclose(
        out.u_achieved - m.u_hover,
        scale * dev,
        rtol=0,
        atol=1e-9 * rng_j.max(),
        err_msg=f"{where}: channels not scaled",
    )
    # higher groups exact whenever they fit (lower groups held at hover); greedy maximality
    target = np.array(m.u_hover)
    exact_so_far = True
    for g in m.priority:
        gi = list(g)
        full = target.copy()
        full[gi] = u[gi]
        fits = _fits(m.Map, full, lo, hi, 1e-7)
        if fits is None:
            return  # too close to the boundary to judge this or any lower group
        if exact_so_far and fits:
            assert np.all(scale[gi] == 1.0), f"{where}: group {g} fits yet was scaled {scale[gi]}"
            err = np.abs(out.u_achieved[gi] - u[gi]) / rng_j[gi]
            assert np.all(err < 1e-9), f"{where}: group {g} must be reproduced exactly, error {err}"
        else:
            exact_so_far = False
            a = float(scale[gi[0]])
            assert np.all(scale[gi] == a), f"{where}: group {g} needs one common factor, got {scale[gi]}"
            assert a < 1.0 or fits, f"{where}: group {g} delivered fully though it does not fit"
            if a < 1.0:
                more = target.copy()
                more[gi] = m.u_hover[gi] + min(a + 1e-5, 1.0) * dev[gi]
                assert _fits(m.Map, more, lo, hi, 1e-9) is not True, f"{where}: α={a} for {g} is not the largest"
        target[gi] = m.u_hover[gi] + scale[gi] * dev[gi]


def _random_demands(m: dc.DecouplerModel, rng: np.random.Generator, n: int) -> np.ndarray:
    auth = geometry.hover_authority(m.Map, m.omega2_hover, m.omega2_min, m.omega2_max)
    a = np.minimum(auth.plus, auth.minus)
    mag = np.exp(rng.uniform(math.log(0.05), math.log(4.0), size=(n, 1)))  # inside … far outside
    return m.u_hover + mag * a * rng.uniform(-1, 1, size=(n, 6))


@pytest.mark.parametrize("policy", ["clip", "prioritized"])
@pytest.mark.parametrize("path", [PATENT_HEX, TILTED_HEX], ids=["patent-hex", "tilted-hex"])
def test_saturation_10000_random_demands(path: Path, policy: str) -> None:
    m = _model(path, policy)
    rng = np.random.default_rng(2024)
    s = dc.initial_state(m)
    n_sat = n_scaled = 0
    for t, u in enumerate(_random_demands(m, rng, 10_000)):
        s, out = dc.decoupler_step(m, s, u)
        _check_tick(m, u, out, f"{path.name}/{policy} tick {t}")
        n_sat += out.saturated
        n_scaled += bool(np.any(out.channel_scale < 1.0))
    assert 1000 < n_sat < 9000, f"the demand mix should be part inside, part outside: {n_sat} saturated"
    if policy == "prioritized":
        assert n_scaled == n_sat, f"every saturated tick scales some group: {n_scaled} vs {n_sat}"


@settings(max_examples=200, deadline=None)
@given(
    policy=st.sampled_from(["clip", "prioritized"]),
    cfg=st.sampled_from([PATENT_HEX, TILTED_HEX]),
    du=st.lists(st.floats(-60.0, 60.0), min_size=3, max_size=3),
    dm=st.lists(st.floats(-8.0, 8.0), min_size=3, max_size=3),
)
def test_saturation_property(policy: str, cfg: Path, du: list[float], dm: list[float]) -> None:
    m = _MODELS[(cfg, policy)]
    u = m.u_hover + np.array(du + dm)
    s = dc.initial_state(m)
    s, out = dc.decoupler_step(m, s, u)
    _check_tick(m, u, out, f"{cfg.name}/{policy}")
    s, out = dc.decoupler_step(m, s, m.u_hover + 0.01)
    _check_tick(m, m.u_hover + 0.01, out, f"{cfg.name}/{policy} after")


_MODELS = {(p, pol): _model(p, pol) for p in (PATENT_HEX, TILTED_HEX) for pol in ("clip", "prioritized")}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(geo=geometries(), seed=st.integers(0, 2**31 - 1), policy=st.sampled_from(["clip", "prioritized"]))
def test_saturation_on_random_geometries(geo, seed: int, policy: str) -> None:
    pos, axes, spins = geo
    assume(_well_conditioned(geometry.effectiveness_from_arrays(pos, axes, spins, 8.5e-6, 1.4e-7)))
    m = _model_for(pos, axes, spins, policy)
    assume(m is not None)
    rng = np.random.default_rng(seed)
    s = dc.initial_state(m)
    for t, u in enumerate(_random_demands(m, rng, 50)):
        s, out = dc.decoupler_step(m, s, u)
        _check_tick(m, u, out, f"random geometry tick {t}")


def test_measured_base_differences_successive_demands() -> None:
    """speed_source = measured: U(t1) of the next tick is the demand (patent's successive samples),
    and the stream can be anchored to the rotors' real speeds (idle at take-off)."""
    m = dc.build_decoupler(load_config(PATENT_HEX).vehicle, DecouplerConfig())
    idle2 = np.full(6, m.omega2_min)
    s = dc.initial_state(m, omega2=idle2)
    np.testing.assert_allclose(s.u_prev, m.Map @ idle2, rtol=1e-12, err_msg="anchored to Map·Ω²_measured")
    u1 = np.array(m.u_hover)
    s1, o1 = dc.decoupler_step(m, s, u1, omega2_now=idle2)
    np.testing.assert_allclose(
        o1.omega2,
        np.linalg.solve(m.Map, u1),
        rtol=1e-9,
        err_msg="first increment from the anchored idle reaches Map⁻¹U",
    )
    np.testing.assert_array_equal(s1.u_prev, u1, err_msg="next U(t1) is the demand, not Map·Ω²_cmd")
    lagging = idle2 + 0.5 * (o1.omega2 - idle2)  # the rotors got half way
    _, o2 = dc.decoupler_step(m, s1, u1, omega2_now=lagging)
    np.testing.assert_allclose(
        o2.omega2, lagging, rtol=1e-12, err_msg="a steady demand commands the measured speed (velocity form)"
    )


def _z_free_interval(m: dc.DecouplerModel, target: np.ndarray) -> tuple[float, float]:
    """Independently: the collective offsets β (added to U_z) for which Map⁻¹(target + β e_z)
    lies in the box; (inf, -inf) when none does."""
    ez = np.zeros(6)
    ez[DOF_INDEX["z"]] = 1.0
    w0, w1 = np.linalg.solve(m.Map, target), np.linalg.solve(m.Map, ez)
    lo_b, hi_b = -np.inf, np.inf
    for a, b in zip(w0, w1):
        if abs(b) < 1e-15:
            if not (m.omega2_min <= a <= m.omega2_max):
                return np.inf, -np.inf
            continue
        l, h = (m.omega2_min - a) / b, (m.omega2_max - a) / b
        l, h = min(l, h), max(l, h)
        lo_b, hi_b = max(lo_b, l), min(hi_b, h)
    return lo_b, hi_b


@pytest.mark.parametrize("path", [PATENT_HEX, TILTED_HEX], ids=["patent-hex", "tilted-hex"])
def test_airmode_trades_altitude_for_attitude(path: Path) -> None:
    """airmode: in the box, never NaN; the top group (pitch, roll) exact whenever some collective
    makes it fit with the other channels at hover; never worse on it than prioritized."""
    air, pri = _model(path, "airmode"), _model(path, "prioritized")
    rng = np.random.default_rng(7)
    top = list(air.priority[0])
    assert DOF_INDEX["z"] not in top, "default priority: attitude above z"
    rng_j = np.diag(air.M_co) * air.omega2_max
    n_exact_needed = n_better = 0
    for t, u in enumerate(_random_demands(air, rng, 3000)):
        _, oa = dc.decoupler_step(air, dc.initial_state(air), u)
        _, op = dc.decoupler_step(pri, dc.initial_state(pri), u)
        w = oa.omega_rad_s
        assert np.all(np.isfinite(w)), f"tick {t}: NaN"
        assert np.all(w >= air.omega_min_rad_s - 1e-9) and np.all(w <= air.omega_max_rad_s + 1e-9), f"tick {t}: {w}"
        e_air = np.linalg.norm((oa.u_achieved - u)[top] / rng_j[top])
        e_pri = np.linalg.norm((op.u_achieved - u)[top] / rng_j[top])
        assert e_air <= e_pri + 1e-9, f"tick {t}: airmode worse than prioritized on the top group ({e_air} > {e_pri})"
        n_better += e_air < e_pri - 1e-6
        target = np.array(air.u_hover)
        target[top] = u[top]
        b_lo, b_hi = _z_free_interval(air, target)
        if b_hi - b_lo > 1e-6 * rng_j[DOF_INDEX["z"]]:  # fits with room to spare for some collective
            n_exact_needed += 1
            assert e_air < 1e-9, f"tick {t}: the top group fits with a free collective but was not exact ({e_air})"
    assert n_exact_needed > 300 and n_better > 100, f"the mix must exercise the trade: {n_exact_needed}, {n_better}"


# --------------------------------------------------------------------------------------------
# saturation policies: chosen once at build, one signature


@pytest.mark.parametrize(
    ("name", "cls"),
    [("clip", sat.ClipSaturation), ("prioritized", sat.PrioritizedSaturation), ("airmode", sat.AirmodeSaturation)],
)
def test_policy_is_chosen_once_at_build(name: str, cls: type) -> None:
    m = _model(PATENT_HEX, name)
    assert isinstance(m.saturation, cls), f"{name}: built {type(m.saturation).__name__}"
    assert m.policy == name, f"model.policy names the policy object: {m.policy}"


def test_unknown_policy_is_a_clear_error() -> None:
    m = _model(PATENT_HEX)
    with pytest.raises(ValueError, match="unknown saturation policy 'nope'"):
        sat.build_policy(
            "nope",
            Map=m.Map,
            xi_hat=m.xi_hat,
            a_dot_xi=m.a_dot_xi,
            M_co=m.M_co,
            omega2_min=m.omega2_min,
            omega2_max=m.omega2_max,
            omega2_hover=m.omega2_hover,
            u_hover=m.u_hover,
            priority=m.priority,
        )


def test_tick_uses_the_policy_object_not_the_name() -> None:
    """Swapping the policy object changes what the tick does: it never branches on a name."""
    from dataclasses import replace

    pri, clip = _model(PATENT_HEX, "prioritized"), _model(PATENT_HEX, "clip")
    swapped = replace(pri, saturation=clip.saturation)
    u = np.array(pri.u_hover) + np.array([0, 0, 0, 0, 0, 40.0])  # far beyond the yaw authority
    _, o_pri = dc.decoupler_step(pri, dc.initial_state(pri), u)
    _, o_clip = dc.decoupler_step(clip, dc.initial_state(clip), u)
    _, o_sw = dc.decoupler_step(swapped, dc.initial_state(swapped), u)
    assert o_pri.saturated and o_clip.saturated, "the demand must leave the box"
    assert not np.allclose(o_pri.omega2, o_clip.omega2), "clip and prioritized must differ on this demand"
    np.testing.assert_array_equal(o_sw.omega2, o_clip.omega2, err_msg="swapped policy object not used")
    # clip by hand: clamp Map⁻¹U into the box
    np.testing.assert_allclose(
        o_clip.omega2,
        np.clip(np.linalg.solve(pri.Map, u), pri.omega2_min, pri.omega2_max),
        rtol=1e-9,
        err_msg="clip = clamp(Map⁻¹U)",
    )


@pytest.mark.parametrize("name", ["clip", "prioritized", "airmode"])
def test_policy_signature_returns_box_command_and_its_wrench(name: str) -> None:
    """Called directly with the tick's data, every policy returns Ω² in the box, Map·Ω² and a
    per-DOF scale, and leaves its inputs untouched."""
    m = _model(TILTED_HEX, name)
    rng = np.random.default_rng(3)
    for u in _random_demands(m, rng, 200):
        s = dc.initial_state(m)
        k = dc.channel_gains(u - s.u_prev, m.a_dot_xi)
        cand = s.omega2 + dc.superpose(k, m.xi_hat)
        if np.all((cand >= m.omega2_min) & (cand <= m.omega2_max)):
            continue
        before = (cand.copy(), k.copy(), s.u_prev.copy(), u.copy())
        w2, u_ach, scale = m.saturation(cand, k, s.u_prev, u)
        assert np.all(w2 >= m.omega2_min) and np.all(w2 <= m.omega2_max), f"{name}: outside the box {w2}"
        np.testing.assert_allclose(u_ach, m.Map @ w2, rtol=1e-12, err_msg=f"{name}: u_achieved = Map·Ω²")
        assert scale.shape == (6,) and np.all(np.isfinite(scale)), f"{name}: scale {scale}"
        for a, b in zip(before, (cand, k, s.u_prev, u)):
            np.testing.assert_array_equal(a, b, err_msg=f"{name}: an input was modified")
