"""Online performance: follow beats as they are heard (the paper's sound
feedback system).

A :class:`Performer` fits the keypose-aware hierarchy of a dance once, then
takes beats one at a time (:meth:`Performer.push_beat`) and streams joint
commands (:meth:`Performer.command`). Each heard beat makes a *plan*: the
Rust weight search of :func:`retempo.scale` over a window of beats
``[b - 1, b + lookahead_beats + 1]`` around the motion beat ``b`` just heard,
on target beat times made of the heard beats and the predicted coming ones.

Design choices (documented behaviour):

- **Count-in.** The first ``count_in`` heard beats (default 1) only set the
  phase and tempo: motion beat 0 lands on heard beat ``count_in``. Before the
  motion starts the robot holds the dance's start posture, and the motion
  blends from rest into the motion over the first half beat (the same C2
  transition as a re-plan), so from then on it is what :func:`retempo.scale`
  plays.
- **Prediction.** Coming beat intervals are extrapolated linearly from the
  intervals since the last tempo change (up to 4); an interval more than 12 %
  off the prediction is a tempo change and restarts the estimate from it.
- **Re-planning.** The new plan replaces the active trajectory from *now*
  (the later of the beat time and the last commanded time, so nothing already
  commanded changes) over a transition ``theta = old + alpha(x) (new - old)``
  with the quintic ``alpha`` of Eq. 16-17, C2 at both ends. Plans keep a
  relative ``margin`` (5 %) of the velocity/acceleration limits free for
  transitions. The kernel has checked the new plan itself in continuous
  time; every transition is checked against the velocity/acceleration
  limits on a grid ``check_oversample`` times denser than the control rate
  with a bound on the overshoot between grid points (its positions are a
  convex combination of two plans within the range). When the new plan
  agrees with the current one over the transition (to 1e-9 of the limits:
  beats where they were predicted) it is switched to without a check, so on
  the planned grid :meth:`Performer.stream` is the offline result, also with
  acceleration limits. When a transition fails, it is lengthened and the new
  plan attenuated (margins 0.15, 0.3, 0.45), then the timing correction is
  eased: plans whose target beats move only 1/2, 1/4 or none of the way from
  the current plan's beats to the heard ones (later beats correct the rest).
  If nothing passes, the beat is logged and the robot keeps the current plan.
- **Degrading instead of freezing.** A plan the kernel finds infeasible (no
  weighting keeps the limits in a window) is searched again with the
  position margin relaxed to 1e-6 of the range (the margin is for
  transitions, which cannot leave the range); if that is infeasible too, the
  complete result is taken (the segments it could not fix at detail level
  0) and each joint that still exceeds a limit there is drawn toward a centre
  pose ``c`` (the middle of its range over the plan, kept 10 % of the range
  inside the limits): ``theta' = c + beta (theta - c)``, ``beta`` from the
  maxima measured on the check grid (with the overshoot bound), so velocity
  and acceleration scale by ``beta`` and positions stay within the range.
  Such plans are logged as ``degraded`` (joints, ``beta``, ``c``). If the
  current plan runs out with no re-plan (beats still coming), the robot
  slows to a halt as below and holds (a ``pause``); the next beat re-enters
  from rest, if need be faded in: the plan drawn toward the posture held by
  ``beta`` = 0.5 ... 0.05, growing at each beat until the full motion.
  Each cause is logged once as a ``logging`` warning (logger
  ``retempo.perform``) and a ``warning`` entry of :attr:`Performer.log`.
- **Near-duplicate beats.** A beat less than 10 % of the predicted interval
  after the previous one (before a tempo is known, of the source's median
  beat interval) is a double trigger: it is merged into the previous beat
  (logged, ``merged``) and changes nothing. Beats that do not go forward
  are an error.
- **Clock.** Commands before the first beat do not move the performance
  clock (nothing is planned yet). While dancing, a command more than
  ``max(1 s, 4 predicted intervals)`` ahead of the clock (the last command or
  beat) is a clock error: it returns the posture at the clock and does not
  advance it (logged, ``clamped command``), so the next beats go on.
- **Beats that stop.** With no beat for more than 2 predicted intervals the
  performer decelerates by slowing its clock smoothly to a halt
  (``theta(sigma(t))`` with ``sigma' `` falling from 1 to 0 by a quintic, so
  velocities only shrink), then moves rest-to-rest (quintic, within the
  limits) to the posture of the last keypose passed and holds it (stop
  reason ``"beats stopped"``). Later beats are logged and ignored (make a
  new Performer to start again). At the end of the motion it decelerates the
  same way into the final posture (``"motion ended"``).
- **Looping** (``loop=True``). The take repeats for as long as beats come:
  with ``P = floor(beats in the take) - 1``, each pass after the first plays
  beats ``[lo, lo + P)`` of the take, its first beat blending the take's
  continuation past ``lo + P`` into its start with the quintic ``alpha``
  (C2). The hierarchy is fitted once on a few passes; later passes re-use
  its second period. Only the beats stopping end a looped performance.
"""

from .performer import Performer
from .report import performance_report, stream_trajectory

__all__ = ["Performer", "performance_report", "stream_trajectory"]
