"""The winch drive: the actual payout rate r follows its setpoint s (the commanded rate) as a
rate-limited first-order system, as a real winch's speed loop does:

    dr/dt = clip((s - r) / tau, -a, a)

with the time constant tau (s) and the acceleration limit a (m/s^2). Far from the setpoint
(|s - r| >= a tau) the rate ramps at the limit; near it, it closes in exponentially. tau = 0 is a
pure rate limiter (a step setpoint gives a linear ramp that ends exactly on it); a = 0 means no
drive: r = s. Within a step the setpoint is linear, s0 -> s1, and the solution is exact and piecewise
analytic (at most three pieces), so r never passes the setpoint.
"""
from __future__ import annotations

import math

# A setpoint ramping at the limit itself, up to rounding of its slope, is followed exactly.
SLOPE_TOLERANCE = 1e-9


def follow(r0: float, s0: float, s1: float, h: float, a: float, tau: float) -> tuple[float, float]:
    """Actual rate at the end of a step of h s (m/s) and its mean over the step (m/s), starting at
    r0 with the setpoint going linearly from s0 to s1, the acceleration limit a (m/s^2; 0: no drive,
    r = s) and the time constant tau (s; 0: a pure rate limit)."""
    if a == 0.0:
        return s1, 0.5 * (s0 + s1)
    if tau == 0.0:
        return _rate_limited(r0, s0, s1, h, a)
    k = (s1 - s0) / h
    band = a * tau                                     # |gap| within which the drive is linear (m/s)
    t, gap, distance = 0.0, s0 - r0, 0.0             # gap = s - r; distance: integral of r (m)
    for _ in range(4):                                 # at most three pieces (saturated / linear)
        d = h - t
        if d <= 0.0:
            break
        outward = abs(gap) >= band and math.copysign(1.0, gap) * k > a    # on the edge, leaving the band
        if abs(gap) <= band and not outward:          # linear: gap -> k tau exponentially
            if abs(k) > a:                             # ... until it reaches the band's edge on k's side
                edge = math.copysign(band, k)
                d = min(d, max(0.0, -tau * math.log((edge - k * tau) / (gap - k * tau))))
            decay = math.exp(-d / tau)
            new_gap = k * tau + (gap - k * tau) * decay
            gap_integral = k * tau * d + (gap - k * tau) * tau * (1.0 - decay)
            if abs(k) > a and d < h - t:
                new_gap = math.copysign(band, k)
        else:                                         # saturated: r ramps at the limit
            sign = math.copysign(1.0, gap)
            closing = a - sign * k
            if closing > 0.0:                         # until the gap has shrunk to the band
                d = min(d, (abs(gap) - band) / closing)
            new_gap = gap - sign * closing * d
            gap_integral = 0.5 * (gap + new_gap) * d
            if closing > 0.0 and d < h - t:
                new_gap = sign * band
        s_start = s0 + k * t
        distance += (s_start + 0.5 * k * d) * d - gap_integral
        t, gap = t + d, new_gap
    return s1 - gap, distance / h


def _rate_limited(r0: float, s0: float, s1: float, h: float, a: float) -> tuple[float, float]:
    """follow() with tau = 0: dr/dt = a sign(s - r) until r meets s, then s's slope clipped to [-a, a]."""
    k = (s1 - s0) / h
    within = abs(k) <= a * (1.0 + SLOPE_TOLERANCE)      # the setpoint's own slope can be followed
    slope = min(max(k, -a), a)
    gap = s0 - r0
    if gap == 0.0:                                      # on the setpoint: follow it
        r1 = s1 if within else r0 + slope * h
        return r1, 0.5 * (r0 + r1)
    sign = math.copysign(1.0, gap)
    closing = a - sign * k                              # rate at which the gap closes (m/s^2)
    if closing <= 0.0 or abs(gap) >= closing * h:      # does not meet the setpoint within the step
        r1 = r0 + sign * a * h
        if sign * (r1 - s1) > 0.0:                      # meets it at the very end: no overshoot by rounding
            r1 = s1
        return r1, 0.5 * (r0 + r1)
    tau = abs(gap) / closing                            # meets the setpoint at t0 + tau
    r_meet = r0 + sign * a * tau
    r1 = s1 if within else r_meet + slope * (h - tau)
    mean = (0.5 * (r0 + r_meet) * tau + 0.5 * (r_meet + r1) * (h - tau)) / h
    return r1, mean
