"""Any controller as a Flatland policy: a ``flatland.core.policy.Policy`` that Flatland's own
``flatland.trajectories.policy_runner.PolicyRunner`` (and its command line) can run on a ``RailEnv``.

Flatland's runner steps *its* env every timestep and asks the policy for every train's Flatland action; our
controllers answer the pending decisions of a step-skipping :class:`~sb3_flatland.sim.simulator.Simulator`. The
adapter keeps a *twin*: at the first timestep of an episode it copies the env Flatland steps (``copy.deepcopy``: the
rail, the timetable, the trains and the malfunction generator's random state) and wraps the copy in the very
simulator that ``scripts/evaluate.py`` builds (step-skipping for decision-level controllers, ``skip_steps=False`` for
Flatland-level ones, the same :class:`~sb3_flatland.sim.options.SimOptions`). The controller drives the twin as
:func:`sb3_flatland.evaluation.run_episode` drives it; every Flatland action dict the twin's env is stepped with is
recorded with the timestep it belongs to, and Flatland's runner is answered from that record. Where our simulator
skips timesteps (no decision pending) the twin has already run ahead with its automatic actions, so the answer is
exactly the one our simulator gave; where a decision is pending the twin stands at Flatland's timestep and the
controller is asked. Flatland and the twin are stepped with the same actions from the same state, so they stay in
step; at every timestep the adapter checks that Flatland's trains stand where the twin's do (configuration and train
state) and raises :class:`~sb3_flatland.errors.FlatlandPolicyError` naming the first one that does not.

The policy needs the env in its observations, which Flatland's runner builds with the env's observation builder: use
``flatland_baselines``' ``FullEnvObservation`` (the observation *is* the env; :data:`OBSERVATION_BUILDER`), as the
Deadlock-Avoidance baseline does. ``sb3_flatland.evaluation.SpecPolicy`` is this adapter for a controller spec read
from the environment, for ``flatland-trajectory-generate-from-policy --policy ...``; docs/flatland.md has the commands.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Optional, Sequence, Union

import numpy as np
from flatland.core.env_observation_builder import DummyObservationBuilder
from flatland.core.policy import Policy
from flatland.envs.rail_env import RailEnv
from flatland.envs.rail_env_action import RailEnvActions
from flatland_baselines.deadlock_avoidance_heuristic.observation.full_env_observation import FullEnvObservation

from sb3_flatland.controllers.base import Controller, FlatlandController
from sb3_flatland.errors import FlatlandPolicyError
from sb3_flatland.sim.metrics import EpisodeMetrics, compute_metrics
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator

if TYPE_CHECKING:
    from flatland.trajectories.trajectories import Trajectory

#: The observation builder the env Flatland steps must have, so that the policy sees that env.
OBSERVATION_BUILDER = FullEnvObservation

ControllerSource = Union[Controller, Callable[[], Controller]]
_DO_NOTHING = RailEnvActions.DO_NOTHING


def _train_states(env: RailEnv) -> list[tuple[Any, int]]:
    """``(current_configuration, TrainState value)`` of every train: what the twin and Flatland's env must agree on."""
    return [(a.current_configuration, int(a.state_machine._state)) for a in env.agents]


@dataclass
class _Episode:
    """One episode's twin: the env Flatland steps, the simulator on its copy, and what the copy was stepped with.

    :ivar actions: timestep -> the Flatland action dict the twin's env was stepped with at that timestep.
    :ivar states: timestep -> :func:`_train_states` of the twin at that timestep (after the step before it).
    :ivar next_time: the timestep Flatland's env must stand at when the policy is asked next.
    """

    env: RailEnv
    sim: Simulator
    controller: Controller
    actions: dict[int, dict[int, int]] = field(default_factory=dict)
    states: dict[int, list] = field(default_factory=dict)
    next_time: int = 0


class ControllerPolicy(Policy[RailEnv, RailEnv, RailEnvActions]):
    """A controller of ours as a Flatland ``Policy``: answers every train's Flatland action at every timestep of the
    env Flatland's runner steps, as our simulator would (see the module's docstring).

    :param controller: the controller, or a factory that builds a fresh one per episode (a controller given itself is
        reset at the start of each episode, as :func:`sb3_flatland.evaluation.run_episode` does).
    :param options: the simulator's options (:class:`SimOptions`, a dict of its fields, or None: the defaults), e.g.
        ``SimOptions(shield=True)`` for the shield.
    :param name: the policy's name (default: the controller's, with the options appended as in a record).
    :raises FlatlandPolicyError: for the shield with a Flatland-level controller (it answers no decisions to mask).
    """

    def __init__(self, controller: ControllerSource, options: SimOptions | dict | None = None,
                 name: Optional[str] = None) -> None:
        self._source = controller
        self.options = SimOptions.of(options)
        if isinstance(controller, Controller):
            self._check_shield(controller)
        base = controller.name if isinstance(controller, Controller) else getattr(controller, "__name__", "controller")
        self.name = name or self.options.name(base)
        self._episode: Optional[_Episode] = None

    # ------------------------------------------------------------------ what Flatland calls
    def act(self, observation: Any, **kwargs) -> RailEnvActions:
        """Not answerable one train at a time: our controllers decide the trains of a timestep together.

        :raises FlatlandPolicyError: always; Flatland's runner calls :meth:`act_many`.
        """
        raise FlatlandPolicyError(f"{self.name} answers all trains of a timestep at once: call act_many, not act")

    def act_many(self, handles: list[int], observations: list[Any], **kwargs) -> dict[int, RailEnvActions]:
        """Every train's Flatland action for the timestep Flatland's env stands at.

        :param handles: the trains Flatland asks about (all of them, from its runner).
        :param observations: the trains' observations; the first must be the env itself (:data:`OBSERVATION_BUILDER`).
        :return: ``{handle: RailEnvActions}`` for every handle asked, DO_NOTHING where our simulator sends nothing
            (Flatland's replay reads a missing action as MOVE_FORWARD, so none is left out).
        :raises FlatlandPolicyError: for observations without the env, an env stepped without asking the policy, or
            trains not where the twin has them.
        """
        env = self._env_of(observations)
        now = int(env._elapsed_steps)
        ep = self._episode
        if ep is None or ep.env is not env or now < ep.next_time:  # a new env, or this one reset
            ep = self._episode = self._start(env)
        elif now != ep.next_time:
            raise FlatlandPolicyError(
                f"{self.name}: Flatland's env stands at timestep {now} but the policy last answered timestep "
                f"{ep.next_time - 1}: it was stepped without asking the policy")
        self._check_in_step(ep, now)
        answered = self._answer(ep, now)
        ep.next_time = now + 1
        return {int(h): RailEnvActions(answered.get(int(h), _DO_NOTHING)) for h in handles}

    # ------------------------------------------------------------------ what our side reads
    @property
    def simulator(self) -> Optional[Simulator]:
        """The current (or last) episode's twin simulator; None before the first timestep."""
        return None if self._episode is None else self._episode.sim

    @property
    def flatland_env(self) -> Optional[RailEnv]:
        """The env Flatland's runner steps in the current (or last) episode; None before the first timestep."""
        return None if self._episode is None else self._episode.env

    def metrics(self) -> EpisodeMetrics:
        """The current (or last) episode's metrics, by :meth:`Simulator.metrics` of its twin (the numbers
        ``scripts/evaluate.py`` records).

        :raises FlatlandPolicyError: before the first timestep.
        """
        if self._episode is None:
            raise FlatlandPolicyError(f"{self.name} has not been asked about any episode yet")
        return self._episode.sim.metrics()

    # ------------------------------------------------------------------ internals
    def _check_shield(self, controller: Controller) -> None:
        if self.options.shield and isinstance(controller, FlatlandController):
            raise FlatlandPolicyError(f"{controller.name} acts on Flatland actions, not decisions: the shield cannot "
                                      "guard it")

    def _env_of(self, observations: Sequence[Any]) -> RailEnv:
        first = observations[0] if len(observations) else None
        if not isinstance(first, RailEnv):
            raise FlatlandPolicyError(
                f"{type(self).__name__} needs the env as every train's observation, got {type(first).__name__}: give "
                f"the env the observation builder {OBSERVATION_BUILDER.__module__}.{OBSERVATION_BUILDER.__name__} "
                "(flatland-trajectory-generate-from-policy --obs-builder ...)")
        return first

    def _start(self, env: RailEnv) -> _Episode:
        """The twin of ``env`` at the timestep it stands at, with the controller reset on it."""
        controller = self._source if isinstance(self._source, Controller) else self._source()
        self._check_shield(controller)
        twin = copy.deepcopy(env)
        # Observations cost time and change nothing in the dynamics: the twin computes none.
        twin.obs_builder = DummyObservationBuilder()
        twin.obs_builder.reset(twin)
        actions: dict[int, dict[int, int]] = {}
        states: dict[int, list] = {int(twin._elapsed_steps): _train_states(twin)}
        step = twin.step

        def recording_step(action_dict: dict) -> tuple:
            # Keyed by the timestep it belongs to: a tree search that restores a snapshot and steps again overwrites
            # its roll-outs' entries, and the last write of every timestep before the twin's is the episode's own.
            t = int(twin._elapsed_steps)
            out = step(action_dict)
            actions[t] = {int(h): int(getattr(a, "value", a)) for h, a in action_dict.items()}
            states[t + 1] = _train_states(twin)
            return out

        # The simulator steps its env only through env.step: recording there sees every action it sends, the
        # automatic ones of skipped timesteps included, without touching the simulator.
        twin.step = recording_step
        skip = not isinstance(controller, FlatlandController)  # as evaluation.make_simulator builds it
        sim = Simulator(twin, skip_steps=skip, options=self.options)  # a step-skipping one settles: recorded too
        controller.reset(sim)
        return _Episode(env=env, sim=sim, controller=controller, actions=actions, states=states,
                        next_time=int(env._elapsed_steps))

    def _check_in_step(self, ep: _Episode, now: int) -> None:
        expected = ep.states.get(now)
        if expected is None:
            raise FlatlandPolicyError(f"{self.name}: the twin has no state for timestep {now}")
        actual = _train_states(ep.env)
        if actual != expected:
            h = next(i for i, (a, b) in enumerate(zip(actual, expected)) if a != b)
            raise FlatlandPolicyError(
                f"{self.name}: at timestep {now} train {h} stands at {actual[h][0]} in state {actual[h][1]} in "
                f"Flatland's env but at {expected[h][0]} in state {expected[h][1]} in the policy's simulator")
        for t in [t for t in ep.states if t < now]:  # answered: what the check needs no more
            del ep.states[t]

    def _answer(self, ep: _Episode, now: int) -> dict[int, int]:
        """The Flatland actions of timestep ``now``: recorded already if the twin ran past it, else the twin's next
        step, which asks the controller (as :func:`sb3_flatland.evaluation.run_episode` does)."""
        sim, controller = ep.sim, ep.controller
        while sim.elapsed_steps <= now:
            if sim.done:
                raise FlatlandPolicyError(
                    f"{self.name}: Flatland asks about timestep {now} but the episode ended at {sim.elapsed_steps}")
            if isinstance(controller, FlatlandController):
                sim.step_raw(controller.flatland_actions(sim))
            else:
                pending = sim.pending
                sim.step(controller.act(sim, pending) if pending else {})
        return ep.actions.pop(now)


def run_flatland_episode(policy: ControllerPolicy, env: RailEnv, data_dir: Path | str, ep_id: str,
                         snapshot_interval: int = 0) -> "Trajectory":
    """Run ``policy`` on ``env`` with Flatland's own ``PolicyRunner`` and write the episode as a Flatland
    ``Trajectory`` under ``data_dir`` (its ``event_logs/`` tables and ``serialised_state/EP_ID.pkl``, the env at the
    start), as ``flatland-trajectory-generate-from-policy`` does.

    Flatland's runner saves ``env`` with ``RailEnvPersister`` and steps the env it loads back from that file, so the
    episode played is the one saved. The env must have the observation builder :data:`OBSERVATION_BUILDER`.

    :param policy: the adapter (its :meth:`ControllerPolicy.metrics` are the episode's afterwards).
    :param env: a reset env at timestep 0 with :data:`OBSERVATION_BUILDER`.
    :param data_dir: the trajectory's folder (made if missing; it must not hold episode ``ep_id`` already).
    :param ep_id: the episode's id in the trajectory's tables.
    :param snapshot_interval: also save the env every that many steps (0: never, the default).
    :return: the ``flatland.trajectories.trajectories.Trajectory`` written.
    :raises FlatlandPolicyError: for an env without :data:`OBSERVATION_BUILDER`.
    """
    # Imported here: Flatland's trajectory modules load pandas, seconds that every import of the evaluator would pay.
    from flatland.trajectories.policy_runner import PolicyRunner

    if not isinstance(env.obs_builder, OBSERVATION_BUILDER):
        raise FlatlandPolicyError(
            f"the env's observation builder is {type(env.obs_builder).__name__}: the policy needs "
            f"{OBSERVATION_BUILDER.__name__} (make_env(level, seed, obs_builder=FullEnvObservation()))")
    return PolicyRunner.create_from_policy(policy=policy, data_dir=Path(data_dir), env=env, ep_id=ep_id,
                                           snapshot_interval=snapshot_interval, tqdm_kwargs={"disable": True})


def flatland_metrics(policy: ControllerPolicy, trajectory: "Trajectory") -> EpisodeMetrics:
    """The metrics of the episode ``policy`` just played under Flatland's runner, from what Flatland holds: arrivals,
    latest arrivals, malfunctions and the timestep count from the env Flatland stepped, departures (a train ever on the
    map) from the trajectory's positions, the total reward from the trajectory's rewards. Flatland has no notion of a
    deadlock, so the deadlocked trains are the ones our simulator found (:meth:`Simulator.deadlock_step`), and the
    decision counts are the simulator's too. Computed by :func:`~sb3_flatland.sim.metrics.compute_metrics`, as
    :meth:`Simulator.metrics` computes ours, so that the two compare field by field.

    :param policy: the adapter, after the episode.
    :param trajectory: the ``Trajectory`` its episode was written to (:func:`run_flatland_episode`).
    :raises FlatlandPolicyError: before the policy played an episode.
    """
    env, sim = policy.flatland_env, policy.simulator
    if env is None or sim is None:
        raise FlatlandPolicyError(f"{policy.name} has not been asked about any episode yet")
    ep_id = trajectory.ep_id
    positions = trajectory.trains_positions
    positions = positions[positions["episode_id"] == ep_id]
    on_map = positions[positions["position"].map(lambda p: p is not None)]
    departed = np.zeros(env.get_num_agents(), dtype=bool)
    departed[on_map["agent_id"].astype(int).unique()] = True
    rewards = trajectory.trains_rewards_dones_infos
    total_reward = float(rewards[rewards["episode_id"] == ep_id]["reward"].sum())
    return compute_metrics(
        arrival_time=np.array([a.arrival_time if a.arrival_time is not None else -1 for a in env.agents], dtype=np.int64),
        latest_arrival=np.array([a.latest_arrival for a in env.agents], dtype=np.int64),
        deadlocked=sim.deadlock_step >= 0,
        departed=departed,
        max_episode_steps=int(env._max_episode_steps),
        elapsed_steps=int(env._elapsed_steps),
        total_reward=total_reward,
        n_decisions=sim.n_decisions,
        n_malfunctions=sum(a.malfunction_handler.num_malfunctions for a in env.agents),
        n_shield_holds=sim.n_shield_holds,
    )


__all__ = ["OBSERVATION_BUILDER", "ControllerPolicy", "flatland_metrics", "run_flatland_episode"]
