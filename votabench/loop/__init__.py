"""The loop: one episode, by the reference evaluator's rules.

* :mod:`~votabench.loop.session`: ``EpisodeSession``, the loop rules in one place (the runner, the env,
  replay and the collector all step through it);
* :mod:`~votabench.loop.env`: the gymnasium env and the registration of its ids;
* :mod:`~votabench.loop.replay`: re-executing recorded planner outputs through the session;
* :mod:`~votabench.loop.fidelity`: the upstream plans and the expert replayed on the symbolic world;
* :mod:`~votabench.loop.workers`: worker processes that never outlive their parent.

Many episodes in flight are :mod:`votabench.runner`'s. Nothing is imported here: ``import votabench``
imports only the env's registration.
"""
