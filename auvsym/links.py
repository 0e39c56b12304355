"""The links between the vehicles: a shared acoustic channel that delays and loses messages.

The paper's consensus (eq. 23) uses, for each neighbour j of agent i, the
quantized relative measurement ``Q(e1i - e1j)``: one message of three
components on the directed link j -> i (`auvsym.channel_load`). Under
``[links] medium = "ideal"`` (the default, the paper's assumption) every
message arrives at once, every control period, and none is lost. Under
``"acoustic"`` (`LinkSettings`):

* **When a vehicle may send.** ``schedule = "tdma"``: agent k (from 1)
  sends in slot k of a cycle of n slots of ``slot`` s, at the first control
  sample of its slot; ``"periodic"``: every agent every ``period`` s.
* **What it sends.** ``policy = "periodic"``: at every opportunity;
  ``"on-change"``: only when the quantized 3-vector differs from the one it
  last sent (both ends start from 0; the sender never learns of a loss, so a
  lost change is never repaired); ``"on-change+heartbeat"``: a change, or a
  refresh when its last message is ``heartbeat`` s old.
* **How it travels.** Each message is lost with probability ``loss``
  (independently per link and message, from ``seed``: the same seed, the
  same losses), else it arrives ``delay + delay_per_m * distance`` s after
  it was sent (the distance between the two vehicles then), at the first
  control sample at or after that. One message is in flight per link: a
  new one sent before the last arrived replaces it (an *overrun*, counted).
* **What the receiver uses.** The last message it got, held; its age (the
  time since that message was sent) is recorded at every use.

**Size.** A component of the logarithmic quantizer's output takes ``0`` or
``+-u_l`` for levels ``l = 1 .. L``, ``L`` the levels up to ``range`` m
(larger magnitudes are sent as the top level): ``b = ceil(log2(2 L + 1))``
bits (`auvsym.channel_load.component_bits`); unquantized, a component is a
float32 (32 bits; the simulation carries it in double). A message is
``3 b + header_bits`` bits. A schedule
whose messages do not fit the channel (`fit`) is bad input, with the
numbers.

With links the consensus rate is 0 (the held messages are piecewise
constant), as under the logarithmic quantizer.
"""

import dataclasses
import math

import casadi as ca
import numpy as np

from .channel_load import component_bits

__all__ = ["MEDIA", "SCHEDULES", "POLICIES", "LinkSettings", "links_from_table", "levels_up_to", "message_bits",
           "top_level", "code",
           "fit", "steps_of",
           "link_step", "opportunity", "LINK_STATE", "initial_link_state", "links_section", "describe_links"]

MEDIA = ("ideal", "acoustic")
SCHEDULES = ("tdma", "periodic")
POLICIES = ("periodic", "on-change", "on-change+heartbeat")
#: s/m: 1 / (1500 m/s), sound in sea water.
SOUND_DELAY_PER_M = 1 / 1500.0
#: Bits of one unquantized component (float32).
FLOAT_COMPONENT_BITS = 32


@dataclasses.dataclass(frozen=True)
class LinkSettings:
    """``[links]`` (module docstring); the default is the paper's ideal link."""

    medium: str = "ideal"
    schedule: str = "tdma"
    slot: float = 0.25  #: s, tdma
    period: float = 1.0  #: s, periodic schedule
    bit_rate: float = 5000.0  #: bit/s, the shared channel
    header_bits: int = 0
    range: float = 100.0  #: m, the largest component a message codes
    delay: float = 0.0  #: s
    delay_per_m: float = SOUND_DELAY_PER_M  #: s/m
    loss: float = 0.0  #: probability a message is lost
    seed: int = 0
    policy: str = "periodic"
    heartbeat: float = 5.0  #: s, on-change+heartbeat

    @property
    def ideal(self):
        """Whether every message arrives at once, every period (the paper's assumption)."""
        return self.medium == "ideal"

    def interval(self, n):
        """s between two opportunities of one vehicle: the TDMA cycle ``n slot``, or `period`."""
        return n * self.slot if self.schedule == "tdma" else self.period


def links_from_table(t):
    """The `LinkSettings` of a ``[links]`` table (a `auvsym.validation.TableReader`)."""
    d = LinkSettings()
    pos = dict(check=lambda x: x > 0, reason="must be positive")
    nonneg = dict(check=lambda x: x >= 0, reason="must be >= 0")
    out = LinkSettings(
        medium=t.string("medium", d.medium, choices=MEDIA), schedule=t.string("schedule", d.schedule, choices=SCHEDULES),
        slot=t.number("slot", d.slot, **pos), period=t.number("period", d.period, **pos),
        bit_rate=t.number("bit_rate", d.bit_rate, **pos), header_bits=t.integer("header_bits", d.header_bits,
                                                                              maximum=10 ** 6),
        range=t.number("range", d.range, **pos), delay=t.number("delay", d.delay, **nonneg),
        delay_per_m=t.number("delay_per_m", d.delay_per_m, **nonneg),
        loss=t.number("loss", d.loss, check=lambda x: 0 <= x < 1, reason="must be in [0, 1)"),
        seed=t.integer("seed", d.seed), policy=t.string("policy", d.policy, choices=POLICIES),
        heartbeat=t.number("heartbeat", d.heartbeat, **pos))
    t.finish()
    return out


def levels_up_to(settings, measurement):
    """``L``: the logarithmic quantizer's positive levels ``u_j = u0 r^(1 - j)``
    (``r = rho1``) with ``u_j / (1 + sigma) <= range``, and ``u0`` itself: ``1 +
    floor(ln(range (1 + sigma) / u0) / ln(1 / r))`` (in closed form: a file's
    tiny sigma would make counting them one by one endless)."""
    sigma, u0 = measurement.sigma, measurement.u0
    x = math.log(settings.range * (1 + sigma) / u0) / math.log((1 + sigma) / (1 - sigma))
    return 1 + max(0, math.floor(x + 1e-12))


def message_bits(settings, measurement):
    """``(bits per component, bits per message)`` of the link's messages
    (module docstring), `measurement` the scenario's measurement quantizer."""
    b = component_bits(1, levels_up_to(settings, measurement)) if measurement.quantized else FLOAT_COMPONENT_BITS
    return b, 3 * b + settings.header_bits


def top_level(settings, measurement):
    """The largest magnitude a message codes: the top level of the
    logarithmic quantizer up to `range` (inf unquantized)."""
    if not measurement.quantized:
        return math.inf
    sigma = measurement.sigma
    return float(measurement.u0 * math.exp((levels_up_to(settings, measurement) - 1)
                                           * math.log((1 + sigma) / (1 - sigma))))


def code(q, settings, measurement):
    """The message of the quantized measurement `q` (CasADi): each
    component's magnitude at most `top_level` (itself otherwise, exactly)."""
    top = top_level(settings, measurement)
    return q if math.isinf(top) else ca.sign(q) * ca.fmin(ca.fabs(q), top)


def fit(settings, measurement, edges, n):
    """None if every opportunity's messages fit the channel, else the
    reason with the numbers. `edges`: the directed links ``(i, j, a)``,
    agent i receiving from j (0-based)."""
    _, bits = message_bits(settings, measurement)
    out = [sum(1 for _, j, _ in edges if j == k) for k in range(n)]
    if settings.schedule == "tdma":
        capacity = settings.bit_rate * settings.slot
        k = int(np.argmax(out))
        need = out[k] * bits
        if need > capacity:
            return (f"agent {k + 1} sends {out[k]} message(s) of {bits} bits = {need} bits in its slot of "
                    f"{settings.slot:g} s, which carries {capacity:g} bits at {settings.bit_rate:g} bit/s "
                    f"(a slot of at least {need / settings.bit_rate:.6g} s, or fewer bits, fits)")
        return None
    need = len(edges) * bits / settings.period
    if need > settings.bit_rate:
        return (f"{len(edges)} links each send a message of {bits} bits every {settings.period:g} s = "
                f"{need:.6g} bit/s on a channel of {settings.bit_rate:g} bit/s (a period of at least "
                f"{len(edges) * bits / settings.bit_rate:.6g} s fits)")
    return None


def steps_of(seconds, dt):
    """`seconds` as a whole number of control periods `dt` (ValueError with the reason otherwise)."""
    k = round(seconds / dt)
    if k < 1 or abs(k * dt - seconds) > 1e-9 * max(seconds, dt):
        raise ValueError(f"must be a whole number of control periods (dt = {dt:g} s)")
    return k


def opportunity(settings, k, sender, n, dt):
    """1 where the agent `sender` (0-based) may send at step `k` (MX), else 0."""
    if settings.schedule == "tdma":
        slot = steps_of(settings.slot, dt)
        return ca.fmod(k, n * slot) == sender * slot
    return ca.fmod(k, steps_of(settings.period, dt)) == 0


#: One link's state, in order: the held message, the time it was sent; the
#: one in flight, its send time and arrival (inf: none); the last one sent
#: and when (-inf: never); the counters: sent, lost, overrun, delivered, the
#: largest and the summed age at use.
LINK_STATE = (("held", 3), ("held_t", 1), ("flight", 3), ("flight_t", 1), ("arrive", 1), ("sent", 3),
              ("sent_t", 1), ("n_sent", 1), ("n_lost", 1), ("n_overrun", 1), ("n_delivered", 1),
              ("age_max", 1), ("age_sum", 1))
LINK_SIZE = sum(s for _, s in LINK_STATE)


def _parts(s):
    """``{name: piece}`` of one link's state `s` (SX or array), in `LINK_STATE` order."""
    out, k = {}, 0
    for name, size in LINK_STATE:
        out[name] = s[k:k + size]
        k += size
    return out


def initial_link_state():
    """One link's state at t = 0: 0 held since t = 0, nothing in flight or sent."""
    init = {"arrive": math.inf, "sent_t": -math.inf}
    return np.concatenate([np.full(s, init.get(name, 0.0)) for name, s in LINK_STATE])


def link_step(settings, dt):
    """``link(s, q, t, may_send, distance, draw) -> (s_next, held)`` for one
    link over one control period (module docstring): `s` its state
    (`LINK_STATE`), `q` the sender's message now, `draw` a uniform number in
    [0, 1) (lost when below `loss`)."""
    s, q = ca.SX.sym("s", LINK_SIZE), ca.SX.sym("q", 3)
    t, may, dist, draw = (ca.SX.sym(v) for v in ("t", "may_send", "distance", "draw"))
    parts = _parts(s)
    due = lambda arrive: arrive <= t + 1e-6 * dt  # noqa: E731  (the first sample at or after the arrival)
    # 1. what was in flight and is due
    old = due(parts["arrive"])
    held = ca.if_else(old, parts["flight"], parts["held"])
    held_t = ca.if_else(old, parts["flight_t"], parts["held_t"])
    arrive = ca.if_else(old, ca.inf, parts["arrive"])
    delivered = parts["n_delivered"] + old
    # 2. what is sent now
    changed = ca.mmax(q != parts["sent"]) > 0
    if settings.policy == "periodic":
        send = may
    elif settings.policy == "on-change":
        send = may * changed
    else:
        send = may * ca.logic_or(changed, t - parts["sent_t"] >= settings.heartbeat - 0.5 * dt)
    lost = send * (draw < settings.loss)
    goes = send * (1 - lost)
    overrun = goes * (arrive < ca.inf)
    flight = ca.if_else(goes, q, parts["flight"])
    flight_t = ca.if_else(goes, t, parts["flight_t"])
    arrive = ca.if_else(goes, t + settings.delay + settings.delay_per_m * dist, arrive)
    # 3. a message without delay is used at once
    now = due(arrive)
    held = ca.if_else(now, flight, held)
    held_t = ca.if_else(now, flight_t, held_t)
    arrive = ca.if_else(now, ca.inf, arrive)
    delivered = delivered + now
    age = t - held_t
    nxt = ca.vertcat(held, held_t, flight, flight_t, arrive, ca.if_else(send, q, parts["sent"]),
                     ca.if_else(send, t, parts["sent_t"]), parts["n_sent"] + send, parts["n_lost"] + lost,
                     parts["n_overrun"] + overrun, delivered, ca.fmax(parts["age_max"], age),
                     parts["age_sum"] + age)
    return ca.Function("link_step", [s, q, t, may, dist, draw], [nxt, held],
                       ["s", "q", "t", "may_send", "distance", "draw"], ["s_next", "held"])


def links_section(settings, measurement, edges, n, states, steps, dt):
    """The ``links`` section of ``summary.json`` (None under the ideal link):
    `states` the final link states, (LINK_SIZE, links)."""
    if settings.ideal:
        return None
    b, bits = message_bits(settings, measurement)
    horizon = steps * dt
    rows = []
    for (i, j, _), s in zip(edges, np.asarray(states).T):
        parts = _parts(s)
        sent = int(parts["n_sent"][0])
        rows.append({"from": j + 1, "to": i + 1, "sent": sent, "lost": int(parts["n_lost"][0]),
                     "overruns": int(parts["n_overrun"][0]), "delivered": int(parts["n_delivered"][0]),
                     "age_at_use_max_s": float(parts["age_max"][0]),
                     "age_at_use_mean_s": float(parts["age_sum"][0]) / steps if steps else None,
                     "bits_per_s": sent * bits / horizon if horizon > 0 else 0.0})
    offered = sum(r["bits_per_s"] for r in rows)
    return {"medium": settings.medium, "schedule": settings.schedule, "policy": settings.policy,
            "interval_s": settings.interval(n), "delay_s": settings.delay, "delay_per_m_s": settings.delay_per_m,
            "loss": settings.loss, "seed": settings.seed, "bits_per_component": b, "bits_per_message": bits,
            "channel_bits_per_s": settings.bit_rate, "offered_bits_per_s": offered,
            "channel_use": offered / settings.bit_rate, "per_link": rows}


def describe_links(section):
    """The ``links`` section in a few lines of text (``auvsym simulate``, the report)."""
    if section is None:
        return ["links: ideal (the paper's assumption): every message at once, every period, none lost"]
    rows = section["per_link"]
    lost = sum(r["lost"] for r in rows)
    sent = sum(r["sent"] for r in rows)
    age = max((r["age_at_use_max_s"] for r in rows), default=0.0)
    lines = [f"links: {section['medium']}, {section['schedule']} every {section['interval_s']:g} s, policy "
             f"{section['policy']}, {section['bits_per_message']} bits a message: {sent} sent, {lost} lost, "
             f"oldest message used {age:.3g} s; {section['offered_bits_per_s']:.3g} bit/s offered on a "
             f"{section['channel_bits_per_s']:g} bit/s channel ({100 * section['channel_use']:.3g} %)"]
    ideal = section.get("ideal_link")
    if ideal is not None:
        lines.append("the same run over the ideal link: " + (
            f"steady-state formation error {ideal['steady_formation_error_max']:.4g} m, position error "
            f"{ideal['steady_position_error_max']:.4g} m" if ideal["completed"] else
            f"diverged at t = {ideal['diverged_t']:g} s"))
    return lines
