"""Monte Carlo of a plan's schedule over the fit's covariance (odin_id.planning.robustness, odin replan)."""

import json
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import stats

from odin_id.cli.main import main
from odin_id.controls import thruster_voltage_control
from odin_id.params import save_params
from odin_id.planning import robustness as R
from odin_id.planning.plan import write_plan
from odin_id.planning.pure import solve_pure
from odin_id.planning.schedule import VOLT_COLUMNS, plan_schedule
from odin_id.runs import PoolGeometry, write_experiment
from odin_id.simulation import simulate


@pytest.fixture(scope="module")
def short_plan(table2):
    target = np.r_[0.5, 0.0, 0.0, np.zeros(9)]
    plan = solve_pure(table2, np.zeros(12), target, ramp_s=0.9).plan
    sched = plan_schedule(plan, table2)
    return plan, sched["t_s"].to_numpy(), sched[list(VOLT_COLUMNS)].to_numpy()


def test_summary_against_analytic_gaussians():
    """End points drawn from known Gaussians: ellipse axes from the eigenvalues, P from chi-square(3)."""
    rng = np.random.default_rng(1)
    n, target = 40000, np.zeros(12)
    a = np.radians(30.0)
    V = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    C = V @ np.diag([0.04**2, 0.01**2]) @ V.T
    ends = np.zeros((n, 12))
    ends[:, :2] = rng.multivariate_normal([0.02, -0.01], C, n)
    ends[:, 2] = rng.normal(0.0, 0.03, n)
    ends[:, 5] = rng.normal(0.0, 0.05, n)
    s = R.arrival_summary(ends, target)
    el = s["xy"]["ellipse_95"]
    assert el["semi_major_m"] == pytest.approx(np.sqrt(5.991464547 * 0.04**2), rel=0.02)
    assert el["semi_minor_m"] == pytest.approx(np.sqrt(5.991464547 * 0.01**2), rel=0.02)
    assert el["orientation_deg"] == pytest.approx(30.0, abs=1.0)
    assert el["centre_m"] == pytest.approx([0.02, -0.01], abs=1e-3)
    assert s["depth_m"]["sd"] == pytest.approx(0.03, rel=0.02)
    assert s["depth_m"]["range_95"] == pytest.approx([-1.96 * 0.03, 1.96 * 0.03], abs=2e-3)
    assert s["yaw_rad"]["sd"] == pytest.approx(0.05, rel=0.02)
    # isotropic 3-D error: |e|^2 / sigma^2 is chi-square with 3 degrees of freedom
    iso = np.zeros((n, 12))
    iso[:, :3] = rng.normal(0.0, 0.2, (n, 3))
    iso[::97, :] = np.nan  # failed simulations are counted and left out
    s = R.arrival_summary(iso, target, radius_m=0.25)
    assert s["failed"] == len(iso[::97])
    assert s["p_within"] == pytest.approx(stats.chi2(3).cdf((0.25 / 0.2) ** 2), abs=3 * s["p_within_se"])
    assert s["miss_m"]["mean"] == pytest.approx(0.2 * 2 * np.sqrt(2 / np.pi), rel=0.02)  # chi(3) mean


@pytest.mark.slow
def test_draws_follow_the_covariance_and_the_seed(table2):
    """Sample covariance of many draws against the given one; one seed, one set of draws."""
    names = ("drag_lin_1", "drag_cubic_2", "h1@+2V")
    cov = np.array([[4.0, 1.0, 0.0], [1.0, 900.0, 0.0], [0.0, 0.0, 0.01]])
    n = 3000
    v, rejected = R.draw_parameter_sets(table2, names, cov, n, seed=3)
    assert rejected == 0
    sd = np.sqrt(np.diag(cov))
    assert np.all(np.abs(v.mean(axis=0) - R.parameter_values(table2, names)) < 4 * sd / np.sqrt(n))
    np.testing.assert_allclose(np.cov(v, rowvar=False) / np.outer(sd, sd), cov / np.outer(sd, sd), atol=0.12)
    again, _ = R.draw_parameter_sets(table2, names, cov, n, seed=3)
    np.testing.assert_array_equal(v, again)
    assert not np.array_equal(v[:5], R.draw_parameter_sets(table2, names, cov, 5, seed=4)[0])
    # a drag standard error far larger than the drag: invalid draws (drag > 0) are drawn again
    wide, rejected = R.draw_parameter_sets(table2, ("drag_lin_1",), [[30.0**2]], 200, seed=0)
    assert rejected > 0 and np.all(wide <= 0)


def test_fit_covariance_full_or_diagonal(table2):
    se = {"drag_lin_1": 2.0, "xB": 0.001}
    p = table2.replace(fit={"standard_error": se})
    names, cov, kind = R.fit_covariance(p)
    assert kind == "diagonal" and names == ("drag_lin_1", "xB")
    np.testing.assert_allclose(cov, np.diag([4.0, 1e-6]))
    rep = {"covariance": {"names": ["drag_lin_1", "xB"], "matrix": [[4.0, 0.001], [0.001, 1e-6]]}}
    names, cov, kind = R.fit_covariance(p, rep)
    assert kind == "full" and cov[0, 1] == 0.001
    with pytest.raises(ValueError, match="standard_error"):
        R.fit_covariance(table2)


def test_monte_carlo_is_the_linearised_map_for_small_covariance(table2, short_plan):
    """For a small covariance each end point is x_nominal + J dtheta, J by central finite differences of
    independent simulations (parameters changed through VehicleParams.replace, not the module's mapping)."""
    plan, t_s, volts = short_plan
    T, names = plan.final_time_s, ("drag_lin_1", "h1@+2V")
    cov = np.diag([0.05**2, 0.002**2])
    v, _ = R.draw_parameter_sets(table2, names, cov, 4, seed=0)
    ends = R.simulate_draws(t_s, volts, T, plan.start, table2, names, v)

    def end(dl, dh):
        p = table2.replace(drag_lin=(table2.drag_lin[0] + dl,) + tuple(table2.drag_lin[1:]))
        new = [list(t.newtons) for t in p.thrusters]
        k = list(p.thrusters[0].volts).index(2.0)
        new[0][k] += dh
        p = p.with_thruster_newtons(new)
        return simulate(
            thruster_voltage_control(t_s, volts, p, t_end=T), p, x0=plan.start, t_eval=[0, T]
        ).x_final

    x0 = end(0.0, 0.0)
    h = (0.05, 0.002)
    J = np.column_stack(
        [(end(h[0], 0) - end(-h[0], 0)) / (2 * h[0]), (end(0, h[1]) - end(0, -h[1])) / (2 * h[1])]
    )
    pred = x0 + (v - R.parameter_values(table2, names)) @ J.T
    spread = np.abs(ends - x0).max(axis=0)
    assert spread[0] > 1e-4  # the parameters move the end point
    np.testing.assert_allclose(ends, pred, atol=0.02 * spread.max())
    s = R.arrival_summary(ends, plan.target)
    Cp = np.cov(pred[:, :2], rowvar=False)
    np.testing.assert_allclose(s["xy"]["covariance_m2"], Cp, rtol=0.05, atol=1e-12)


def test_same_seed_same_numbers_on_one_or_two_dask_workers(table2, short_plan):
    """Draws up front, pure tasks: the end points do not depend on the client or the worker count."""
    from distributed import Client, LocalCluster

    plan, t_s, volts = short_plan
    names, cov = ("drag_lin_1", "xB"), np.diag([4.0, 1e-6])
    v, _ = R.draw_parameter_sets(table2, names, cov, 6, seed=7)
    loop = R.simulate_draws(t_s, volts, plan.final_time_s, plan.start, table2, names, v)
    for workers in (1, 2):
        with LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=False, dashboard_address=None
        ) as c:
            with Client(c) as client:
                got = R.simulate_draws(
                    t_s, volts, plan.final_time_s, plan.start, table2, names, v, client=client
                )
        np.testing.assert_array_equal(got, loop)


def test_rank_plans_and_distinct_optima():
    rows = [
        {"plan": "fast", "time_s": 10.0, "expected_miss_m": 0.3},
        {"plan": "robust", "time_s": 11.0, "expected_miss_m": 0.1},
        {"plan": "worse", "time_s": 12.0, "expected_miss_m": 0.2},
    ]
    out = R.rank_plans(rows)
    assert [r["plan"] for r in out] == ["robust", "worse", "fast"]
    assert {r["plan"]: r["pareto"] for r in out} == {"fast": True, "robust": True, "worse": False}
    assert {r["plan"]: r["rank_by_time"] for r in out} == {"fast": 1, "robust": 2, "worse": 3}
    pl = [SimpleNamespace(final_time_s=t) for t in (10.0, 10.000001, 12.0, 11.0, 12.0000001)]
    res = SimpleNamespace(start_plans=tuple(pl) + (None,), best_start=0, final_time_s=10.0)
    assert [j for j, _ in R.distinct_optima(res)] == [3, 2]


@pytest.fixture()
def mc_run(tmp_path, table2):
    d = tmp_path / "run"
    d.mkdir()
    target = np.r_[0.5, 0.2, 0.0, np.zeros(9)]
    write_plan(solve_pure(table2, np.zeros(12), target, ramp_s=0.9).plan, d / "plan.json")
    write_experiment(d, name="mc-test", pool=PoolGeometry(25.0, 16.0, 5.0), plan="plan.json")
    se = {"drag_lin_1": 3.0, "drag_lin_2": 3.0, "h1@+2V": 0.2}
    refit = table2.replace(drag_lin=(-30.0, -30.0, -30.0), fit={"standard_error": se})
    save_params(refit, d / "refit.toml")
    return d


def test_cli_monte_carlo_end_to_end(mc_run, capsys):
    """odin replan --monte-carlo: the json's ellipse is that of the end points it reports; same seed,
    same file; the figure and the manifest are written."""
    d = mc_run
    args = ["replan", str(d), "--params", str(d / "refit.toml"), "--method", "pure", "--monte-carlo", "4"]
    assert main(args + ["--seed", "5"]) == 0
    out = capsys.readouterr().out
    assert "95 % ellipse" in out and "P(end within 0.25 m" in out and "standard errors only" in out
    folder = d / "derived" / "replan"
    s = json.loads((folder / "montecarlo.json").read_text())
    assert s["covariance_kind"] == "diagonal" and s["draws"] == 4 and s["seed"] == 5
    assert s["parameters"] == ["drag_lin_1", "drag_lin_2", "h1@+2V"]
    assert [r["plan"] for r in s["plans"]] == ["replanned"]
    assert (folder / "montecarlo.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (folder / "montecarlo.manifest.json").exists()
    first = s["arrival"]
    assert main(args + ["--seed", "5", "--radius", "0.5"]) == 0
    again = json.loads((folder / "montecarlo.json").read_text())
    assert again["arrival"]["xy"] == first["xy"] and again["radius_m"] == 0.5


def test_cli_monte_carlo_without_standard_errors_is_one_line(mc_run, table2, capsys):
    d = mc_run
    save_params(table2, d / "plain.toml")
    assert (
        main(["replan", str(d), "--params", str(d / "plain.toml"), "--method", "pure", "--monte-carlo", "4"])
        == 2
    )
    err = capsys.readouterr().err
    assert "standard_error" in err and "Traceback" not in err


def test_rank_plans_recommends_the_fastest_as_robust_as_the_most_robust():
    """Per-draw misses made up so that the answer is known: a slower plan whose misses are lower on every
    draw by far more than the noise is recommended; one lower only within the noise of the paired
    difference is not (the faster one is as robust), nor one slower and no more robust."""
    rng = np.random.default_rng(0)
    base = 0.3 + 0.05 * rng.standard_normal(400)
    rows = [
        {"plan": "fast", "time_s": 10.0, "expected_miss_m": base.mean()},
        {"plan": "robust", "time_s": 11.0, "expected_miss_m": (base - 0.1).mean()},
        {"plan": "same", "time_s": 12.0, "expected_miss_m": (base - 0.1 - 1e-4).mean()},
    ]
    noise = 0.01 * rng.standard_normal(400)  # "same" differs from "robust" by 1e-4 m with 1e-2 m noise
    misses = [base, base - 0.1, base - 0.1 - 1e-4 + noise - noise.mean()]
    out = {r["plan"]: r for r in R.rank_plans(rows, misses)}
    assert [p for p, r in out.items() if r["recommended"]] == ["robust"]
    se = np.std(misses[1] - misses[2], ddof=1) / np.sqrt(400)
    assert out["robust"]["miss_excess_se_m"] == pytest.approx(se)
    assert out["same"]["rank_by_miss"] == 1 and out["fast"]["rank_by_miss"] == 3
    # without the draws' misses: the lowest expected miss (ties: the faster)
    assert [r["plan"] for r in R.rank_plans(rows) if r["recommended"]] == ["same"]


def test_distinct_optima_leave_out_the_chosen_starts_siblings():
    """The chosen start's coarse time (before its polish) is the chosen optimum too: a start that ended
    there is not another optimum, however far the polish moved the final time."""
    pl = [SimpleNamespace(final_time_s=t) for t in (10.0, 10.000001, 12.0)]
    res = SimpleNamespace(start_plans=tuple(pl), best_start=0, final_time_s=9.9)
    assert [j for j, _ in R.distinct_optima(res)] == [2]


@pytest.fixture()
def two_optima_run(tmp_path, table2):
    """A run whose replanning on the refit model (linear drag -30) finds more than one STPP optimum:
    2 m of surge, 2 switchings, 8 starts of seed 0."""
    d = tmp_path / "run"
    d.mkdir()
    target = np.r_[2.0, 0.0, 0.0, np.zeros(9)]
    write_plan(solve_pure(table2, np.zeros(12), target, ramp_s=0.9).plan, d / "plan.json")
    write_experiment(d, name="optima", pool=PoolGeometry(25.0, 16.0, 5.0), plan="plan.json")
    se = {"drag_lin_1": 3.0, "h1@+2V": 0.3, "h2@+2V": 0.3}
    refit = table2.replace(drag_lin=(-30.0, -30.0, -30.0), fit={"standard_error": se})
    save_params(refit, d / "refit.toml")
    return d, refit, se


@pytest.mark.slow
def test_local_optima_ranked_by_independently_simulated_misses(two_optima_run, capsys):
    """`odin replan --monte-carlo`: every distinct local optimum is listed with its time and expected miss,
    and the ranking and the recommended plan follow from misses recomputed here: the same seeded draws,
    the parameters set through VehicleParams.replace / with_thruster_newtons (not the module's mapping),
    each plan's schedule simulated with another integrator (RK45)."""
    from odin_id.planning.plan import plan_from_dict, read_plan

    d, refit, se = two_optima_run
    n, seed = 6, 0
    args = ["replan", str(d), "--params", str(d / "refit.toml"), "--method", "stpp", "--switches", "2"]
    assert main(args + ["--monte-carlo", str(n), "--seed", str(seed)]) == 0
    capsys.readouterr()
    folder = d / "derived" / "replan"
    rep = json.loads((folder / "replan.json").read_text())
    s = json.loads((folder / "montecarlo.json").read_text())
    assert len(rep["local_optima"]) >= 1 and len(s["plans"]) == 1 + len(rep["local_optima"])
    plans = {"replanned": read_plan(folder / "plan.json")}
    for opt in rep["local_optima"]:
        plans[f"local optimum (start {opt['start']})"] = plan_from_dict(opt["plan"])
    times = sorted(p.final_time_s for p in plans.values())
    assert all(b > a * (1 + 1e-3) for a, b in zip(times, times[1:])), "distinct optima"

    names = tuple(se)
    values, _ = R.draw_parameter_sets(refit, names, np.diag([v**2 for v in se.values()]), n, seed)

    def params_of(v):
        p = refit.replace(drag_lin=(v[0],) + tuple(refit.drag_lin[1:]))
        new = [list(t.newtons) for t in p.thrusters]
        for k, name in ((1, "h1"), (2, "h2")):
            i = [t.name for t in p.thrusters].index(name)
            new[i][list(p.thrusters[i].volts).index(2.0)] = v[k]
        return p.with_thruster_newtons(new)

    misses = {}
    for label, pl in plans.items():
        sched = plan_schedule(pl, refit)
        t_s, volts = sched["t_s"].to_numpy(), sched[list(VOLT_COLUMNS)].to_numpy()
        T = pl.final_time_s
        misses[label] = np.array(
            [
                np.linalg.norm(
                    simulate(
                        thruster_voltage_control(t_s, volts, params_of(v), t_end=T),
                        params_of(v),
                        x0=pl.start,
                        t_eval=[0, T],
                        method="RK45",
                        rtol=1e-8,
                        atol=1e-10,
                    ).x_final[:3]
                    - pl.target[:3]
                )
                for v in values
            ]
        )
    rows = {r["plan"]: r for r in s["plans"]}
    assert sorted(rows) == sorted(plans)
    for label, m in misses.items():
        assert rows[label]["time_s"] == pytest.approx(plans[label].final_time_s)
        assert rows[label]["expected_miss_m"] == pytest.approx(m.mean(), rel=1e-4, abs=1e-6)
    by_miss = sorted(misses, key=lambda k: (misses[k].mean(), plans[k].final_time_s))
    assert [r["plan"] for r in s["plans"]] == by_miss
    best = misses[by_miss[0]]
    robust = [
        k
        for k in by_miss
        if misses[k].mean() - best.mean() <= 2 * np.std(misses[k] - best, ddof=1) / np.sqrt(n)
    ]
    assert s["recommended"] == min(robust, key=lambda k: plans[k].final_time_s)
    assert [r["plan"] for r in s["plans"] if r["recommended"]] == [s["recommended"]]


def test_cli_prints_the_recommended_plan(capsys):
    """`odin replan --monte-carlo` names the plan the ranking recommends (a summary with known rows)."""
    from odin_id.cli.replan import print_montecarlo

    arrival = {
        "draws": 10,
        "failed": 0,
        "xy": {"ellipse_95": {"semi_major_m": 0.1, "semi_minor_m": 0.05, "orientation_deg": 10.0}},
        "depth_m": {"sd": 0.01, "range_95": [-0.02, 0.02]},
        "yaw_rad": {"sd": 0.01, "range_95": [-0.02, 0.02]},
        "p_within": 0.9,
        "p_within_se": 0.05,
    }
    arrival["xy"]["mean_error_m"] = [0.01, -0.01]
    rows = [
        {"rank_by_miss": 1, "plan": "slow", "time_s": 17.0, "expected_miss_m": 0.05, "p_within": 1.0,
         "pareto": True, "recommended": True},
        {"rank_by_miss": 2, "plan": "fast", "time_s": 15.8, "expected_miss_m": 0.30, "p_within": 0.4,
         "pareto": True, "recommended": False},
    ]  # fmt: skip
    summary = {
        "arrival": arrival,
        "covariance_kind": "full",
        "draws": 10,
        "seed": 0,
        "parameters": ["a"],
        "radius_m": 0.25,
        "plans": rows,
        "recommended": "slow",
    }
    print_montecarlo(summary)
    out = capsys.readouterr().out
    assert "recommended: slow" in out
    assert [ln for ln in out.splitlines() if "<- recommended" in ln] == [
        ln for ln in out.splitlines() if ". slow " in ln
    ]
