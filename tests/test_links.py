"""The links between the vehicles (auvsym.links): one link's state machine
against hand-worked message sequences, the schedule, the message size
against its closed form, the fit to the channel, and whole runs."""

import json
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from auvsym.cli import main
from auvsym.links import (LinkSettings, _parts, initial_link_state, link_step, message_bits, opportunity,
                          top_level)
from auvsym.scenario import load_scenario
from auvsym.simulation import simulate

DATA = Path(__file__).parents[1] / "auvsym" / "data" / "scenarios"
ADMISSIBLE = (DATA / "paper-admissible.toml").read_text()
ACOUSTIC = (DATA / "bluerov2-acoustic.toml").read_text()




def drive(settings, dt, messages, may=None, draws=None, distance=0.0):
    """One link over a sequence of control periods: the held message at each
    step and the final state. `messages` (N, 3); `may` 0/1 per step (default
    all 1); `draws` the uniform numbers (default 0.99: never lost)."""
    f = link_step(settings, dt)
    s = initial_link_state()
    n = len(messages)
    may = np.ones(n) if may is None else may
    draws = np.full(n, 0.99) if draws is None else draws
    held = []
    for k in range(n):
        s, h = (np.array(v).ravel() for v in f(s, messages[k], k * dt, may[k], distance, draws[k]))
        held.append(h)
    return np.array(held), _parts(s)


def acoustic(**kw):
    return LinkSettings(medium="acoustic", **kw)


def test_a_message_is_held_from_the_first_sample_at_or_after_its_arrival():
    # delay 0.1 s + 0.5 s/m x 0.2 m = 0.2 s: sent at t = 0 (step 0), used from t = 0.2 s (step 2 at dt = 0.1)
    dt = 0.1
    msgs = np.array([[1.0, 2.0, 3.0]] + [[1.0, 2.0, 3.0]] * 4)
    held, s = drive(acoustic(delay=0.1, delay_per_m=0.5, policy="on-change"), dt, msgs, distance=0.2)
    np.testing.assert_array_equal(held[:2], 0.0)
    np.testing.assert_array_equal(held[2:], [[1.0, 2.0, 3.0]] * 3)
    assert s["n_sent"][0] == 1 and s["n_delivered"][0] == 1  # on-change: nothing new to send after step 0
    # its age at use: 0.2 s at step 2, then 0.3, 0.4; before it the initial 0 held since t = 0 (ages 0, 0.1)
    assert s["age_max"][0] == pytest.approx(0.4) and s["age_sum"][0] == pytest.approx(0 + 0.1 + 0.2 + 0.3 + 0.4)


def test_on_change_never_repairs_a_lost_change_and_the_heartbeat_does_within_one_heartbeat():
    dt = 0.1
    msgs = np.array([[0.0, 0.0, 0.0]] * 2 + [[0.5, 0.0, 0.0]] * 48)
    draws = np.full(50, 0.99)
    draws[2] = 0.0  # the change at step 2 is lost
    stale, s = drive(acoustic(loss=0.5, policy="on-change"), dt, msgs, draws=draws)
    np.testing.assert_array_equal(stale, 0.0)  # the receiver holds 0 forever: the sender never resends
    assert s["n_sent"][0] == 1 and s["n_lost"][0] == 1 and s["n_delivered"][0] == 0
    repaired, s = drive(acoustic(loss=0.5, policy="on-change+heartbeat", heartbeat=1.0), dt, msgs, draws=draws)
    first = int(np.flatnonzero(repaired[:, 0] == 0.5)[0])
    # the first send was at step 0 (the initial 0, a refresh of nothing: never sent before), the lost change at
    # step 2; the heartbeat resends at step 12, 1 s after step 2
    assert first == 12 and (first - 2) * dt <= 1.0 + 1e-12
    assert s["n_lost"][0] == 1 and np.all(repaired[first:, 0] == 0.5)


def test_a_message_sent_before_the_last_arrived_replaces_it_and_is_counted():
    dt = 0.1
    msgs = np.array([[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0], [3.0, 0, 0], [3.0, 0, 0], [3.0, 0, 0], [3.0, 0, 0]])
    held, s = drive(acoustic(delay=0.25, delay_per_m=0.0), dt, msgs)  # periodic: a message every step
    # each message needs 0.25 s: the one of step k arrives at step k + 3, but those of steps k + 1, k + 2 replace it
    assert s["n_overrun"][0] >= 4
    assert np.all(held[:, 0] == 0.0)  # nothing ever lands while a new one keeps replacing it


@pytest.mark.parametrize("n, slot_steps", [(4, 1), (3, 5)])
def test_tdma_gives_agent_k_the_first_sample_of_slot_k(n, slot_steps):
    dt = 0.05
    settings = acoustic(schedule="tdma", slot=slot_steps * dt)
    k = ca.MX.sym("k")
    f = ca.Function("may", [k], [ca.vertcat(*[opportunity(settings, k, j, n, dt) for j in range(n)])])
    table = np.array([np.array(f(step)).ravel() for step in range(3 * n * slot_steps)])
    for step, row in enumerate(table):
        expected = np.zeros(n)
        if step % slot_steps == 0:
            expected[(step // slot_steps) % n] = 1
        np.testing.assert_array_equal(row, expected)


@pytest.mark.parametrize("sigma, u0, rng", [(0.4, 0.01, 100.0), (0.8, 0.05, 10.0), (0.2, 0.001, 1000.0)])
def test_the_message_size_is_the_levels_up_to_the_range_in_sign_zero_and_index(sigma, u0, rng):
    sc = load_scenario("paper-admissible")
    from auvsym.quantizers import MeasurementQuantizer
    meas = MeasurementQuantizer("logarithmic", sigma, u0)
    settings = acoustic(range=rng, header_bits=32)
    # closed form: levels u_j = u0 r^(1 - j), r = (1 - sigma)/(1 + sigma), counted while u_j/(1 + sigma) <= range
    # (and the first, u0): L = 1 + floor(ln(range (1 + sigma)/u0) / ln(1/r)) when range (1 + sigma) >= u0
    r = (1 - sigma) / (1 + sigma)
    L = 1 + math.floor(math.log(rng * (1 + sigma) / u0) / math.log(1 / r))
    b = math.ceil(math.log2(2 * L + 1))
    assert message_bits(settings, meas) == (b, 3 * b + 32)
    assert top_level(settings, meas) == pytest.approx(u0 * r ** (1 - L))
    assert sc.measurement.quantized


def test_unquantized_measurements_are_sent_as_float32():
    from auvsym.quantizers import MeasurementQuantizer
    assert message_bits(acoustic(), MeasurementQuantizer("none", 0.0, 0.01)) == (32, 96)


def _file(tmp_path, text, name="links.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def with_links(base, links, duration=None):
    text = base.split("[links]")[0] + "\n[links]\n" + links
    if duration is not None:
        text = text.replace("duration = 60.0", f"duration = {duration}")
    return text


@pytest.mark.parametrize("links, key, words", [
    ('medium = "acoustic"\nslot = 0.05\nbit_rate = 400.0', "links.bit_rate",
     "agent 1 sends 2 message(s) of 47 bits = 94 bits in its slot of 0.05 s, which carries 20 bits"),
    ('medium = "acoustic"\nschedule = "periodic"\nperiod = 0.05\nbit_rate = 5000.0', "links.bit_rate",
     "8 links each send a message of 47 bits every 0.05 s = 7520 bit/s on a channel of 5000 bit/s"),
    ('medium = "acoustic"\nslot = 0.07', "links.slot", "whole number of control periods"),
    ('medium = "acoustic"\nloss = 1.0', "links.loss", "must be in [0, 1)"),
    ('medium = "radio"', "links.medium", "'radio'"),
    ('medium = "acoustic"\npolicy = "sometimes"', "links.policy", "'sometimes'"),
    ('medium = "acoustic"\nwhen = 3', "links.when", "3"),
])
def test_a_link_that_does_not_fit_or_is_malformed_is_refused_with_the_numbers(tmp_path, capsys, links, key, words):
    text = with_links(ACOUSTIC, links + "\nheader_bits = 32")
    path = _file(tmp_path, text)
    assert main(["show", path]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and path in err[0] and key in err[0] and words in err[0], err


def test_an_acoustic_link_without_delay_or_loss_at_every_period_is_the_ideal_link_bit_for_bit(tmp_path):
    """The link's machinery is transparent when the channel is perfect: the
    same trajectory, bit for bit, as the paper's ideal link; and its bits
    a second are the 150 kbit/s a link auvsym's load figure gives for
    periodic messaging on paper-admissible (5 bits a component every 1e-4 s)."""
    short = ADMISSIBLE.replace("duration = 60.0", "duration = 0.3")
    ideal = simulate(load_scenario(_file(tmp_path, short, "ideal.toml")))
    linked = simulate(load_scenario(_file(tmp_path, short + '\n[links]\nmedium = "acoustic"\nschedule = "periodic"\n'
                                          'period = 1e-4\nbit_rate = 1e9\ndelay = 0.0\ndelay_per_m = 0.0\n',
                                          "linked.toml")))
    for key, value in ideal.data.items():
        assert np.array_equal(value, linked.data[key], equal_nan=True), key
    rows = linked.summary.links["per_link"]
    assert all(r["lost"] == 0 and r["age_at_use_max_s"] == 0 and r["sent"] == 3000 for r in rows)
    assert all(r["bits_per_s"] == pytest.approx(150e3) for r in rows)
    assert ideal.summary.links is None


def test_losses_follow_the_seed(tmp_path):
    runs = {}
    for seed in (1, 1, 2):
        text = ACOUSTIC.replace("seed = 1", f"seed = {seed}").replace("duration = 60.0", "duration = 10.0")
        res = simulate(load_scenario(_file(tmp_path, text, f"s{seed}.toml")))
        runs.setdefault(seed, []).append(res)
    a, b = runs[1]
    assert a.summary.links == b.summary.links
    assert all(np.array_equal(a.data[k], b.data[k]) for k in a.data)
    lost = lambda r: [x["lost"] for x in r.summary.links["per_link"]]  # noqa: E731
    assert lost(runs[2][0]) != lost(a) and sum(lost(a)) > 0


def test_the_built_in_acoustic_fleet_holds_formation_and_reports_its_links(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "bluerov2-acoustic", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    links = s["links"]
    assert links["medium"] == "acoustic" and links["bits_per_message"] == 47 and len(links["per_link"]) == 8
    # the TDMA cycle of 0.2 s: at most 300 opportunities a link in 60 s; on change with a 1 s heartbeat, fewer
    assert all(0 < r["sent"] <= 300 and r["lost"] <= r["sent"] for r in links["per_link"])
    loss = sum(r["lost"] for r in links["per_link"]) / sum(r["sent"] for r in links["per_link"])
    assert 0.05 < loss < 0.15  # 10 % of the messages
    assert links["offered_bits_per_s"] < links["channel_bits_per_s"]
    # it holds its 3 m square within 10 cm (6.1 cm measured); over the ideal link within 5 mm (1.1 mm): the link's cost
    assert s["steady_state"]["formation_error_max"] < 0.1 and s["completed"]
    ideal = simulate(load_scenario("bluerov2-acoustic").with_changes(links=LinkSettings()))
    assert ideal.summary.steady_state.formation_error_max < 0.005 < s["steady_state"]["formation_error_max"]
    # the summary's comparison is that run: the same scenario over the ideal link, the same numbers
    versus = links["ideal_link"]
    assert versus["completed"] and versus["steady_formation_error_max"] == ideal.summary.steady_state.formation_error_max
    assert "the same run over the ideal link: steady-state formation error" in text
    assert "links: acoustic, tdma every 0.2 s" in text


def test_every_key_of_the_links_section_is_documented(tmp_path):
    res = simulate(load_scenario(_file(tmp_path, ACOUSTIC.replace("duration = 60.0", "duration = 1.0"), "d.toml")))
    doc = (Path(__file__).parents[1] / "docs" / "summary.md").read_text()
    keys = set(res.summary.links) | set(res.summary.links["per_link"][0])
    assert "`links`" in doc and not sorted(k for k in keys if f"`{k}`" not in doc)


def test_a_sweep_over_the_link_carries_its_columns(tmp_path):
    from auvsym import app
    res = app.sweep("bluerov2-acoustic", sets=["links.loss=0,0.5"], duration=5.0, workers=1, out=tmp_path / "sw")
    rows = sorted(res.rows, key=lambda r: r["grid"])
    assert [r["links.loss"] for r in rows] == [0.0, 0.5] and all(r["status"] == "ok" for r in rows)
    assert rows[0]["messages_lost_fraction"] == 0.0 and 0.3 < rows[1]["messages_lost_fraction"] < 0.7
    assert all(r["ideal_link_steady_formation_error_max"] is not None for r in rows)
    assert rows[1]["message_age_max_s"] > rows[0]["message_age_max_s"]
    # the sampled loop over the link (loss-free analysis: the same radius for both), not the ideal link's
    assert rows[0]["spectral_radius"] == rows[1]["spectral_radius"] == pytest.approx(0.99354201, abs=1e-8)


def test_hostile_link_numbers_neither_hang_the_loader_nor_the_check(tmp_path):
    """A sigma of 1e-12 has 4.6e12 levels up to 100 m (counted in closed form,
    not one by one), and a slot of a day at 20 Hz a cycle of 6.9e6 periods
    (its quiet periods one matrix power): both load and check in seconds."""
    import time
    from auvsym.verification.sampling_period import check_sampling_period
    text = ACOUSTIC.replace("sigma = 0.4", "sigma = 1e-12").replace("slot = 0.05", "slot = 86400.0")
    t0 = time.perf_counter()
    sc = load_scenario(_file(tmp_path, text, "hostile.toml"))
    assert message_bits(sc.links, sc.measurement) == (44, 3 * 44 + 32)  # ceil(log2(2 x 4.6e12 + 1)) = 44
    result = check_sampling_period(sc)
    assert time.perf_counter() - t0 < 30
    assert "a cycle of 6912000 periods" in result.detail
