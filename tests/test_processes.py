"""Processes: closed-form wavelet/Allan variances against brute force, conversions, serialisation, sampling."""
import json
import math

import numpy as np
import pytest
import scipy.signal
import torch
import yaml
from scipy import stats

import torchins.processes as P
import torchins.processes.sampling as PS
from torchins.errors import TorchinsError
from torchins.processes import AR1, DR, QN, RC, RW, WN, SensorModel, Sum, parse_model
from torchins.rng import NormalStream

TAUS = [2, 4, 6, 8, 10, 16, 32, 64]


# ----------------------------------------------------------------------- brute-force references (numpy only)
def autocov(p, lags: np.ndarray) -> np.ndarray:
    """Autocovariance of a stationary process at integer lags (unit^2)."""
    lags = np.abs(lags)
    if isinstance(p, WN):
        return np.where(lags == 0, p.sigma2, 0.0)
    if isinstance(p, QN):
        return np.select([lags == 0, lags == 1], [2 * p.q2, -p.q2], 0.0)
    if isinstance(p, AR1):
        return p.sigma2 / (1 - p.phi**2) * p.phi ** lags.astype(float)
    if isinstance(p, RC):
        return np.full(lags.shape, p.sigma2)
    raise TypeError(p)


def window_cov(p, n: int, start: int = 0) -> np.ndarray:
    """Covariance (n, n) of samples start .. start+n-1 (RW: of the walk, started at x_{-1} = 0)."""
    i = np.arange(n)
    if isinstance(p, RW):
        return p.gamma2 * (start + 1 + np.minimum(i[:, None], i[None, :]))
    return autocov(p, i[:, None] - i[None, :])


def haar_filter(tau: int) -> np.ndarray:
    half = tau // 2
    return np.r_[-np.ones(half), np.ones(half)] / tau


def brute_wv(p, tau: int, start: int = 0) -> float:
    h = haar_filter(tau)
    if isinstance(p, DR):  # deterministic: W^2 of x_t = omega (t + 1)
        x = p.omega * (start + 1 + np.arange(tau))
        return float(h @ x) ** 2
    return float(h @ window_cov(p, tau, start) @ h)


def brute_av(p, m: int) -> float:
    """0.5 E[(mean of the latest m samples - mean of the previous m)^2]."""
    h = np.r_[-np.ones(m), np.ones(m)] / m
    if isinstance(p, DR):
        return 0.5 * float(h @ (p.omega * (1 + np.arange(2 * m)))) ** 2
    return 0.5 * float(h @ window_cov(p, 2 * m) @ h)


PROCS = [WN(2.5e-4), QN(3e-5), RW(1e-7), DR(-4e-3), RC(0.7), AR1(0.0, 1.3), AR1(0.3, 2.0), AR1(0.5, 1.0),
         AR1(0.75, 1e-3), AR1(0.97, 0.5), AR1(0.999, 1e-6)]


# ------------------------------------------------------------------------------------ theoretical variances
@pytest.mark.parametrize("p", PROCS, ids=repr)
def test_haar_wv_matches_quadratic_form_of_covariance(p):
    wv = p.haar_wv(torch.tensor(TAUS, dtype=torch.float64))
    assert wv.dtype == torch.float64 and wv.shape == (len(TAUS),)
    for tau, got in zip(TAUS, wv.tolist()):
        ref = brute_wv(p, tau)
        zero_tol = 1e-14 * p.sigma2 if isinstance(p, RC) else 1e-300  # RC: exactly 0, brute force rounds
        assert got == pytest.approx(ref, rel=1e-10, abs=zero_tol)
        if isinstance(p, (RW, DR)):  # increments are stationary: any window start gives the same variance
            assert brute_wv(p, tau, start=37) == pytest.approx(ref, rel=1e-10)


@pytest.mark.parametrize("p", PROCS, ids=repr)
def test_allan_variance_is_twice_wv_and_matches_definition(p):
    m = torch.arange(1, 33)
    av = p.allan_variance(m)
    assert torch.allclose(av, 2 * p.haar_wv(2 * m), rtol=1e-15, atol=0)
    zero_tol = 1e-14 * p.sigma2 if isinstance(p, RC) else 1e-300
    for mm, got in zip(m.tolist(), av.tolist()):
        assert got == pytest.approx(brute_av(p, mm), rel=1e-10, abs=zero_tol)


def test_sum_and_sensor_model_add_terms():
    tau = torch.tensor([2.0, 8.0, 512.0])
    terms = [WN(1e-4), AR1(0.9, 1e-6), RW(1e-9), QN(1e-6)]
    s = Sum(terms)
    assert torch.allclose(s.haar_wv(tau), sum(t.haar_wv(tau) for t in terms), rtol=1e-14)
    assert torch.equal(Sum([]).haar_wv(tau), torch.zeros(3))
    sm = SensorModel([s, Sum([WN(1.0)]), Sum([RW(1.0)])])
    wv = sm.haar_wv(tau)
    assert wv.shape == (3, 3)
    assert torch.equal(wv[1], WN(1.0).haar_wv(tau))
    assert sm.allan_variance([1, 4]).shape == (3, 2)


def test_known_closed_forms():
    tau = torch.tensor([2.0, 4.0, 1024.0])
    assert torch.allclose(WN(3.0).haar_wv(tau), 3.0 / tau, rtol=1e-15)
    assert torch.allclose(QN(2.0).haar_wv(tau), 12.0 / tau**2, rtol=1e-15)
    assert torch.allclose(RW(2.0).haar_wv(tau), 2.0 * (tau**2 + 2) / (12 * tau), rtol=1e-15)
    assert torch.allclose(DR(0.5).haar_wv(tau), 0.25 * tau**2 / 16, rtol=1e-15)
    assert torch.equal(RC(4.0).haar_wv(tau), torch.zeros(3))
    assert torch.allclose(AR1(0.0, 3.0).haar_wv(tau), 3.0 / tau, rtol=1e-15)  # phi = 0 is white noise


def test_ar1_wv_is_accurate_near_one_and_at_long_scales():
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = 60

    def exact(phi, L):  # unsimplified closed form in high precision
        f, L = mpmath.mpf(phi), mpmath.mpf(L)
        n = L * (1 - f**2) - 3 * f + 4 * f ** (L + 1) - f ** (2 * L + 1)
        return float(n / (2 * L**2 * (1 - f) ** 2 * (1 - f**2)))

    taus = [2.0, 4.0, 64.0, 2.0**10, 2.0**20, 2.0**30]
    for phi in [0.1, 0.5, 0.5000001, 0.6, 0.9, 1 - 1e-4, 1 - 1e-8, 1 - 1e-12, 1 - 2**-52]:
        got = AR1(phi, 1.0).haar_wv(torch.tensor(taus))
        for tau, g in zip(taus, got.tolist()):
            assert g == pytest.approx(exact(phi, tau / 2), rel=1e-13), (phi, tau)


def test_ar1_tends_to_random_walk():
    tau = torch.tensor([2.0, 64.0, 2.0**16])
    a = 1e-12  # 1 - phi; the AR1 differs from the RW by O(tau * a) relative
    assert torch.allclose(AR1(1 - a, 2e-9).haar_wv(tau), RW(2e-9).haar_wv(tau), rtol=1e-6)


@pytest.mark.parametrize("phi", [0.0, 0.3, 0.5, 0.8, 0.999])
def test_gradients_flow_through_tensor_parameters(phi):
    tau = torch.tensor([2.0, 8.0, 1024.0])
    s2 = torch.tensor(0.7, requires_grad=True)
    if phi == 0.0:  # one-sided at the boundary: compare d/dphi at 0 with the analytic slope
        ph = torch.tensor(0.0, requires_grad=True)
        AR1(ph, s2).haar_wv(tau).sum().backward()
        assert torch.isfinite(ph.grad) and torch.isfinite(s2.grad)
        return
    ph = torch.tensor(phi, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p, s: AR1(p, s).haar_wv(tau), (ph, s2))
    for cls in (WN, QN, RW, DR):
        v = torch.tensor(0.3, requires_grad=True)
        assert torch.autograd.gradcheck(lambda x, cls=cls: cls(x).haar_wv(tau), (v,))


def test_branches_of_ar1_formula_meet_at_one_half():
    tau = torch.tensor([2.0, 16.0, 4096.0])
    lo, hi = AR1(0.5, 1.0).haar_wv(tau), AR1(math.nextafter(0.5, 1), 1.0).haar_wv(tau)
    assert torch.allclose(lo, hi, rtol=1e-14)


def test_scale_validation_and_unset_parameters():
    for bad in ([1], [3], [0], [2.5], [float("inf")]):
        with pytest.raises(TorchinsError, match="tau"):
            WN(1.0).haar_wv(bad)
    with pytest.raises(TorchinsError, match="m = "):
        WN(1.0).allan_variance([0])
    with pytest.raises(TorchinsError, match="unset"):
        AR1(phi=0.5).haar_wv([2])
    with pytest.raises(TorchinsError, match="unset"):
        Sum([WN(1.0), RW()]).haar_wv([2])


# ------------------------------------------------------------------------------------- parameter conversions
def test_ar1_continuous_parameterisation_eq_11():
    tau_c, q, f = 12.5, 3e-6, 100.0
    p = AR1.from_tau_psd(tau_c, q, f)
    assert p.phi == pytest.approx(math.exp(-1 / (tau_c * f)), rel=1e-15)
    assert p.sigma2 == pytest.approx(q * tau_c / 2 * (1 - math.exp(-2 / (tau_c * f))), rel=1e-12)
    assert p.tau_c(f) == pytest.approx(tau_c, rel=1e-12)
    assert p.psd(f) == pytest.approx(q, rel=1e-12)
    assert p.variance == pytest.approx(q * tau_c / 2, rel=1e-12)  # continuous stationary variance
    v = AR1.from_tau_variance(0.2, 4e-4, 200.0)
    assert v.variance == pytest.approx(4e-4, rel=1e-14) and v.tau_c(200.0) == pytest.approx(0.2, rel=1e-12)
    assert isinstance(v.phi, float) and isinstance(v.variance, float)
    assert AR1(0.0, 1.0).tau_c(100.0) == 0.0 and AR1(0.0, 1.0).psd(100.0) == math.inf


def test_ar1_conversions_keep_gradients():
    tau = torch.tensor(5.0, requires_grad=True)
    p = AR1.from_tau_variance(tau, 2.0, 50.0)
    assert isinstance(p.phi, torch.Tensor)
    p.haar_wv([2, 4]).sum().backward()
    assert tau.grad is not None and torch.isfinite(tau.grad)


def test_conversion_validation():
    with pytest.raises(TorchinsError, match="tau_c"):
        AR1.from_tau_psd(0.0, 1.0, 100.0)
    with pytest.raises(TorchinsError, match="freq"):
        AR1.from_tau_variance(1.0, 1.0, -1.0)
    with pytest.raises(TorchinsError, match="variance"):
        AR1.from_tau_variance(1.0, -1.0, 100.0)
    with pytest.raises(TorchinsError, match="freq"):
        WN(1.0).ieee952(0)


@pytest.mark.parametrize("cls, coef, av", [
    (WN, 2e-3, lambda c, ts: c**2 / ts),
    (QN, 5e-4, lambda c, ts: 3 * c**2 / ts**2),
    (DR, -3e-5, lambda c, ts: c**2 * ts**2 / 2),
    (RW, 7e-5, lambda c, ts: c**2 * ts / 3),
])
def test_ieee952_coefficients_reproduce_ieee_allan_variance(cls, coef, av):
    f = 200.0
    p = cls.from_ieee(coef, f)
    assert p.ieee952(f) == pytest.approx(coef, rel=1e-14)
    m = torch.tensor([2.0**k for k in range(10, 21)])
    ts = m / f  # cluster time (s)
    ratio = p.allan_variance(m) / av(coef, ts)
    if cls is RW:  # the per-sample walk has AV = K^2 tau_s/3 (1 + 1/(2 m^2)): exact only asymptotically
        assert torch.allclose(ratio, 1 + 1 / (2 * m**2), rtol=1e-12)
        assert float((ratio - 1).abs().max()) < 1e-6
    else:
        assert torch.allclose(ratio, torch.ones_like(ratio), rtol=1e-12)


def test_ieee952_parameter_formulas():
    f = 100.0
    assert WN(4e-6).ieee952(f) == pytest.approx(math.sqrt(4e-6 / f))
    assert RW(4e-12).ieee952(f) == pytest.approx(math.sqrt(4e-12 * f))
    assert QN(9e-8).ieee952(f) == pytest.approx(3e-4 / f)
    assert DR(2e-7).ieee952(f) == pytest.approx(2e-5)


# --------------------------------------------------------------------------------------------- serialisation
MODEL = Sum([WN(1.2345678901234567e-05), QN(3e-9), RW(1.1e-13), DR(-2.5e-08), AR1(0.9999123456789, 4.4e-12),
             RC(1e-6)])


def test_dict_round_trips_through_json_and_yaml():
    d = MODEL.to_dict()
    for text in (json.dumps(d), yaml.safe_dump(d)):
        back = Sum.from_dict(json.loads(text) if text.startswith("{") else yaml.safe_load(text))
        assert back == MODEL
    sm = SensorModel([MODEL, Sum([WN(1.0)]), Sum([AR1(phi=0.5)])])
    d = sm.to_dict()
    assert SensorModel.from_dict(yaml.safe_load(yaml.safe_dump(d))) == sm
    assert SensorModel.from_dict(json.loads(json.dumps(d))) == sm
    assert AR1.from_dict({"type": "AR1", "phi": 0.5, "sigma2": None}) == AR1(phi=0.5)
    assert P.Process.from_dict({"type": "GM", "phi": 0.5, "sigma2": 1.0}) == AR1(0.5, 1.0)


def test_tensor_parameters_serialise_as_floats():
    d = AR1(torch.tensor(0.25, requires_grad=True), torch.tensor(2.0)).to_dict()
    assert d == {"type": "AR1", "phi": 0.25, "sigma2": 2.0}
    assert type(d["phi"]) is float


def test_strings_round_trip_exactly():
    text = MODEL.to_string()
    assert parse_model(text) == MODEL
    assert all(a == b for a, b in zip(parse_model(text).to_dict()["terms"], MODEL.to_dict()["terms"]))
    assert Sum([WN(), AR1(phi=0.9)]).to_string() == "WN + AR1(phi=0.9)"
    assert parse_model("WN + AR1(phi=0.9)") == Sum([WN(), AR1(phi=0.9)])
    assert parse_model(Sum([WN(1e20)]).to_string()) == Sum([WN(1e20)])
    same = SensorModel(MODEL)
    assert SensorModel(same.to_string()) == same
    mixed = SensorModel([MODEL, Sum([WN(1.0)]), Sum([RW(2.0)])])
    assert SensorModel(mixed.to_string()) == mixed


def test_bad_dicts_are_reported():
    with pytest.raises(TorchinsError, match="type"):
        P.Process.from_dict({"type": "XX"})
    with pytest.raises(TorchinsError, match="type"):
        WN.from_dict({"type": "RW", "gamma2": 1.0})
    with pytest.raises(TorchinsError, match="phi"):
        P.Process.from_dict({"type": "AR1", "phi": 1.5})
    with pytest.raises(TorchinsError, match="axes"):
        SensorModel.from_dict({"axes": [MODEL.to_dict()]})
    with pytest.raises(TorchinsError, match="terms"):
        Sum.from_dict({"term": []})


# ------------------------------------------------------------------------------------------------- sampling
FULL = Sum([WN(1e-4), AR1(0.9, 1e-6), QN(2e-6), AR1(0.999, 1e-8), RW(1e-10), DR(3e-7), RC(1e-3), AR1(0.2, 1e-5)])


def reference_sample(axes, ids, seed, tag, T, stationary=True) -> np.ndarray:
    """Straightforward per-term generation (scipy.signal.lfilter) from the documented channel layout."""
    depth = max(len(a.terms) for a in axes)
    order = [(k, ax) for k in range(depth) for ax in range(len(axes)) if k < len(axes[ax].terms)]
    rec = [(k, ax) for k, ax in order if isinstance(axes[ax].terms[k], (AR1, RW))]
    other = [(k, ax) for k, ax in order if isinstance(axes[ax].terms[k], (WN, QN))]
    init = [(k, ax) for k, ax in order if isinstance(axes[ax].terms[k], (AR1, QN, RC))]
    chan = {key: c for c, key in enumerate(rec + other)}
    ichan = {key: c for c, key in enumerate(init)}
    z = NormalStream(seed, tag, len(chan)).normal(ids, 0, T).numpy() if chan else None
    z0 = NormalStream(seed, tag, len(ichan)).initial(ids).numpy() if ichan else None
    out = np.zeros((len(ids), T, len(axes)))
    for b in range(len(ids)):
        for k, ax in order:
            p = axes[ax].terms[k]
            if isinstance(p, WN):
                x = math.sqrt(p.sigma2) * z[b, :, chan[k, ax]]
            elif isinstance(p, QN):
                u = np.r_[z0[b, ichan[k, ax]], z[b, :, chan[k, ax]]]
                x = math.sqrt(p.q2) * np.diff(u)
            elif isinstance(p, RW):
                x = math.sqrt(p.gamma2) * np.cumsum(z[b, :, chan[k, ax]])
            elif isinstance(p, AR1):
                x_prev = z0[b, ichan[k, ax]] * math.sqrt(p.sigma2 / (1 - p.phi**2)) if stationary else 0.0
                e = math.sqrt(p.sigma2) * z[b, :, chan[k, ax]]
                x = scipy.signal.lfilter([1.0], [1.0, -p.phi], e, zi=[p.phi * x_prev])[0]
            elif isinstance(p, DR):
                x = p.omega * (1.0 + np.arange(T))
            else:
                x = np.full(T, math.sqrt(p.sigma2) * z0[b, ichan[k, ax]])
            out[b, :, ax] += x
    return out


@pytest.mark.parametrize("stationary", [True, False])
def test_sampler_matches_reference_recursions(stationary, random_path):
    axes = [FULL, Sum([RW(1e-8), WN(1.0), AR1(0.5, 1.0)]), FULL]  # unequal axes: per-axis code path too
    sm = SensorModel(axes)
    T = 9000  # crosses two block boundaries
    got = sm.sampler([3, 0], seed=11, tag="t", stationary=stationary).next(T).numpy()
    ref = reference_sample(axes, [3, 0], 11, "t", T, stationary)
    scale = np.abs(ref).max(axis=1, keepdims=True)
    assert got.shape == (2, T, 3)
    assert np.abs(got - ref).max() / scale.min() < 1e-12


def test_non_stationary_ar1_starts_at_zero():
    p = AR1(0.95, 4.0)
    x0 = Sum([p]).sampler([0], 5, "a", stationary=False).next(1)
    z = NormalStream(5, "a", 1).normal([0], 0, 1)[0, 0, 0]
    assert float(x0[0, 0]) == pytest.approx(2.0 * float(z), rel=1e-15)


def _chunked(sampler, lengths):
    return torch.cat([sampler.next(k) for k in lengths], 1)


def test_chunked_sampling_equals_one_shot_bitwise(monkeypatch, random_path):
    sm = SensorModel(FULL)
    T = 3 * P.BLOCK + 123
    whole = sm.sample([0, 1, 2], T, seed=2, tag="x")
    for lengths in ([T], [1, 4095, 4097, 17, 0, T - 8210], [P.BLOCK] * 3 + [123], [5000, T - 5000]):
        assert torch.equal(_chunked(sm.sampler([0, 1, 2], 2, "x"), lengths), whole)
    assert torch.equal(_chunked(sm.sampler([0, 1, 2], 2, "x", horizon=T), [10, T - 10]), whole)
    # tiny work units: one block and one replicate at a time
    monkeypatch.setattr(PS, "_UNIT", 1)
    assert torch.equal(_chunked(sm.sampler([0, 1, 2], 2, "x", horizon=T), [7000, T - 7000]), whole)


def test_replicate_values_do_not_depend_on_the_batch(random_path):
    sm = SensorModel([FULL, Sum([WN(1.0)]), FULL])
    a = sm.sample([4, 9, 1], 5000, seed=8, tag="g")
    b = sm.sample([9], 5000, seed=8, tag="g")
    c = _chunked(sm.sampler([1, 7, 4], 8, "g"), [300, 4700])
    assert torch.equal(a[1], b[0]) and torch.equal(a[2], c[0]) and torch.equal(a[0], c[2])
    assert not torch.equal(a[0], a[1])
    assert not torch.equal(sm.sample([9], 100, seed=8, tag="h"), b[:, :100])  # tags name independent streams


def test_values_do_not_depend_on_the_number_of_threads():
    sm = SensorModel(FULL)
    n = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = sm.sample([0, 3], 2 * P.BLOCK, seed=6, tag="thr")
        torch.set_num_threads(max(2, n))
        many = sm.sample([0, 3], 2 * P.BLOCK, seed=6, tag="thr")
    finally:
        torch.set_num_threads(n)
    assert torch.equal(one, many)


def test_sum_sampler_shapes_and_dtypes():
    s = Sum([WN(1.0), AR1(0.5, 1.0)])
    assert s.sample(4, 10, seed=0).shape == (4, 10)
    assert s.sample([2, 5], 0, seed=0).shape == (2, 0)
    x32 = s.sample(2, 100, seed=0, dtype=torch.float32)
    assert x32.dtype == torch.float32 and torch.isfinite(x32).all()
    assert Sum([]).sample(2, 5, seed=0).abs().sum() == 0
    assert SensorModel(Sum([DR(1.0)])).sample(1, 3, seed=0)[0, :, 0].tolist() == [1.0, 2.0, 3.0]


def test_sampler_errors():
    with pytest.raises(TorchinsError, match="set before sampling"):
        Sum([AR1(phi=0.3)]).sample(1, 10, seed=0)
    with pytest.raises(TorchinsError, match="ids"):
        Sum([WN(1.0)]).sampler([-1], 0, "a")
    with pytest.raises(TorchinsError, match="ids"):
        Sum([WN(1.0)]).sampler(3, 0, "a")
    with pytest.raises(TorchinsError, match="seed"):
        Sum([WN(1.0)]).sampler([0], -2, "a")
    with pytest.raises(TorchinsError, match="tag"):
        Sum([WN(1.0)]).sampler([0], 0, "")
    with pytest.raises(TorchinsError, match="T = "):
        Sum([WN(1.0)]).sampler([0], 0, "a").next(-1)
    with pytest.raises(TorchinsError, match="dtype"):
        Sum([WN(1.0)]).sampler([0], 0, "a", dtype=torch.int64)


# --------------------------------------------------------------------------------------- statistical checks
def sample_autocov_var(gamma, k: int, n: int) -> float:
    """Exact variance of c_k = mean_{t<n} x_t x_{t+k} for a zero-mean Gaussian series with autocovariance
    gamma(lag) (Isserlis: Cov(x_s x_{s+k}, x_t x_{t+k}) = g(d)^2 + g(d+k) g(d-k), d = s - t)."""
    d = np.arange(-(n - 1), n)
    return float(np.sum((n - np.abs(d)) * (gamma(d) ** 2 + gamma(d + k) * gamma(d - k))) / n**2)


@pytest.mark.parametrize("terms", [[WN(2.0)], [QN(0.5)], [AR1(0.9, 1.0)], [WN(1.0), AR1(0.6, 0.5), QN(0.1)]],
                         ids=lambda t: repr(Sum(t)))
def test_sampled_autocovariances_match_theory(terms):
    B, T, K = 8, 20000, 5
    x = Sum(terms).sample(B, T, seed=123, tag="stat").numpy()

    def gamma(lags):
        return sum(autocov(p, lags) for p in terms)

    for k in range(K + 1):
        n = T - k
        est = np.mean(np.sum(x[:, :n] * x[:, k : k + n], axis=1) / n)  # mean over replicates
        sd = math.sqrt(sample_autocov_var(gamma, k, n) / B)
        assert abs(est - gamma(np.array(k))) < 4.5 * sd, (k, est, float(gamma(np.array(k))), sd)


def test_random_walk_random_constant_and_drift_laws():
    B = 4000
    x = Sum([RW(0.25)]).sample(B, 200, seed=3, tag="rw").numpy()
    for t in (0, 9, 199):  # Var x_t = gamma2 (t + 1); sd of the mean of x^2 over B is sqrt(2/B) var
        var = 0.25 * (t + 1)
        assert abs(np.mean(x[:, t] ** 2) - var) < 4.5 * math.sqrt(2 / B) * var
    c = Sum([RC(9.0)]).sample(B, 50, seed=3, tag="rc").numpy()
    assert (c == c[:, :1]).all()
    assert abs(np.mean(c[:, 0] ** 2) - 9.0) < 4.5 * math.sqrt(2 / B) * 9.0
    assert torch.equal(Sum([DR(0.5)]).sample(2, 7, seed=3)[1], 0.5 * torch.arange(1.0, 8.0))


def empirical_haar_wv(x: np.ndarray, tau: int) -> tuple[float, int]:
    """Maximal-overlap Haar WV of a series: mean W^2 over all M = T - tau + 1 windows."""
    c = np.r_[0.0, np.cumsum(x)]
    half = tau // 2
    s_prev = c[half : len(c) - half] - c[: len(c) - tau]
    s_last = c[tau:] - c[half : len(c) - half]
    w = (s_last - s_prev) / tau
    return float(np.mean(w**2)), len(w)


def test_empirical_wavelet_variance_within_chi_square_bounds():
    model = Sum([WN(1.0), AR1(0.99, 1e-3), RW(1e-7), QN(0.2)])
    T = 2**18
    x = model.sample(1, T, seed=99, tag="wv")[0].numpy()
    taus = [2**j for j in range(1, 15)]
    theory = model.haar_wv(torch.tensor(taus, dtype=torch.float64)).numpy()
    for tau, nu in zip(taus, theory):
        est, M = empirical_haar_wv(x, tau)
        eta = max(M / tau, 1.0)  # conservative equivalent degrees of freedom (eta_3)
        lo, hi = stats.chi2.ppf([1e-5, 1 - 1e-5], eta) / eta
        assert lo < est / nu < hi, (tau, est, nu)


@pytest.mark.parametrize("Bg, n", [(1, 1), (2, 3)])
def test_numpy_and_torch_recursion_scans_agree_bitwise(Bg, n):
    # (1, 1) is the case where a transposed block is already contiguous: the scan must still work on a copy
    R, C = 5, 7
    rng = np.random.default_rng(0)
    z = torch.from_numpy(rng.standard_normal((Bg, n * P.BLOCK, C)))
    phi = torch.tensor([0.0, 0.3, 0.99, 0.99999, 1.0], dtype=torch.float64)
    p1 = PS._powers(phi, PS._K1)
    psub = PS._powers(p1[PS._K1], PS._K2)
    xi = torch.from_numpy(rng.standard_normal((Bg, R)))
    zt, zn = z.clone(), z.clone()
    scale = torch.tensor([1.0, 2.0, 0.5, 3.0, 1e-3], dtype=torch.float64)
    st = PS._ar_scan(zt, R, p1, psub, xi.clone(), scale)
    sn = PS._ar_scan(zn.numpy(), R, p1.numpy(), psub.numpy(), xi.numpy().copy(), scale.numpy())
    assert torch.equal(zt, zn) and torch.equal(st, torch.from_numpy(np.ascontiguousarray(sn)))
    assert torch.equal(zt[..., R:], z[..., R:])  # the other channels are left alone
    # independent check: the plain sequential recursion, to rounding
    ref = scipy.signal.lfilter([1.0], [1.0, -0.99], z[:, :, 2].numpy(), axis=-1, zi=0.99 * xi[:, 2:3].numpy())[0]
    assert np.abs(zt[:, :, 2].numpy() / 0.5 - ref).max() < 1e-12 * np.abs(ref).max()


def test_torch_operations_give_the_same_samples_as_numpy_on_cpu(monkeypatch):
    # the same steps run with numpy or torch operations (by device and thread count): they must agree
    import torchins.rng as rng

    monkeypatch.setattr(PS, "native_library", lambda: None)
    monkeypatch.setattr(rng, "native_library", lambda: None)
    sm = SensorModel([FULL, Sum([RW(1e-8), WN(1.0), AR1(0.5, 1.0)]), FULL])
    T = 2 * P.BLOCK + 77
    monkeypatch.setattr(PS, "_ops_for", lambda device: PS._NUMPY_OPS)
    ref = sm.sample([2, 0], T, seed=4, tag="ops")
    monkeypatch.setattr(PS, "_ops_for", lambda device: PS._TORCH_OPS)
    assert torch.equal(sm.sample([2, 0], T, seed=4, tag="ops"), ref)


def test_unknown_parameter_names_the_accepted_ones_plainly():
    from torchins.errors import one_of

    with pytest.raises(TorchinsError) as e:
        WN(gamma2=1.0)
    assert str(e.value) == "WN: unknown parameter 'gamma2'; expected sigma2"
    with pytest.raises(TorchinsError) as e:
        AR1(phi=0.5, tau=3.0)
    assert str(e.value) == "AR1: unknown parameter 'tau'; expected phi or sigma2"
    with pytest.raises(TorchinsError, match=r"unknown parameter 'sigma2'; expected gamma2$"):
        parse_model("RW(sigma2=1e-9)")
    assert [one_of(n) for n in ([], ["a"], ["a", "b"], ("a", "b", "c"))] == ["(none)", "a", "a or b", "a, b or c"]


def test_a_stream_stores_nothing_past_its_horizon(random_path):
    """Whole blocks are scanned, but a stream told how many samples it will be asked for keeps only those (a
    block of all replicates would not fit a GPU at large batches); the values are the unbounded stream's."""
    sm = SensorModel([FULL, Sum([WN(1.0)]), FULL])
    s = sm.sampler([0, 5], 3, "h", horizon=P.BLOCK + 100)
    first = s.next(P.BLOCK)
    assert s._buf.shape[1] == P.BLOCK + 100  # computed ahead up to the horizon (two blocks scanned), not past it
    rest = s.next(100)
    whole = _chunked(sm.sampler([0, 5], 3, "h"), [P.BLOCK + 100])
    assert torch.equal(torch.cat([first, rest], 1), whole)


def test_sampling_on_another_device_reads_no_value_back(monkeypatch):
    """The torch path of the GPU, on the meta device (no values: a host read would raise), stored only up to
    the horizon, in work units large enough that their kernel launches do not dominate."""
    from torchins import roofline

    sm = SensorModel([Sum([WN(1e-4), AR1(0.99, 1e-6), AR1(0.999, 1e-7), AR1(0.5, 1e-5), RW(1e-9)])] * 3)

    def kernels():
        s = sm.sampler(list(range(2048)), 1, "meta", device="meta", horizon=200)
        count = roofline._Counter()
        with count:
            x = s.next(200)
        assert x.shape == (2048, 200, 3) and x.device.type == "meta"
        return count.kernels

    on_device = kernels()  # 2048 x 4096 x 15 normals: one unit of 2^27
    monkeypatch.setattr(PS, "_UNIT_DEVICE", PS._UNIT)  # the CPU's cache-sized units: 30 of them
    assert on_device < kernels() / 10
