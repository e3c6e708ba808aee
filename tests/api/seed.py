"""A small league as a run leaves it mid-training, for the API tests and the dashboard test."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import sqlalchemy as sa

from league.store.db import write_session
from league.store.jobs import claim, enqueue, heartbeat
from league.store.models import NashEvaluation
from league.store.registry import (
    PoolOption,
    add_member,
    add_skill_pool_version,
    create_population,
    create_run,
    record_meta_strategy,
    register_policy,
)
from league.store.results import Side, record_result

# hl-0 against hl-1, from both seatings: (wins, draws, losses) as side A saw them.
HL0_VS_HL1 = (7, 1, 2)
HL1_VS_HL0 = (3, 0, 7)
HL0_VS_HL2 = (2, 2, 6)
STAGE2_WEIGHTS = [0.2, 0.3, 0.5]


@dataclass(frozen=True)
class League:
    run_id: int
    serve_v1: int
    serve_v2: int
    hl: tuple[int, int, int]
    stage2: int
    fsp: int
    running_job: int
    queued_job: int
    nash_evaluation: int


def seed_league(engine: sa.Engine) -> League:
    with write_session(engine) as session:
        run = create_run(session, "hcsp-demo", {"seed": 1})
        run.status = "running"
        serve_v1 = register_policy(session, run.id, "serve-v1", "skill", skill="serve", role="FirstPass", stage=1)
        serve_v2 = register_policy(
            session, run.id, "serve-v2", "skill", skill="serve", role="FirstPass", stage=3, parent_id=serve_v1.id
        )
        hl0 = register_policy(session, run.id, "hl-0", "high_level", stage=2)
        hl1 = register_policy(session, run.id, "hl-1", "high_level", stage=2, parent_id=hl0.id)
        hl2 = register_policy(session, run.id, "hl-2", "high_level", stage=2, parent_id=hl1.id)
        stage2 = create_population(session, run.id, "Stage II PSRO", "psro_nash")
        add_member(session, stage2.id, hl0.id)
        record_meta_strategy(session, stage2.id, 0, "psro_nash", [1.0])
        add_member(session, stage2.id, hl1.id)
        record_meta_strategy(session, stage2.id, 1, "psro_nash", [0.5, 0.5])
        add_member(session, stage2.id, hl2.id)
        record_meta_strategy(session, stage2.id, 2, "psro_nash", STAGE2_WEIGHTS)
        fsp = create_population(session, run.id, "FSP baseline", "fsp")
        add_member(session, fsp.id, hl0.id)
        add_member(session, fsp.id, hl1.id)
        record_meta_strategy(session, fsp.id, 0, "fsp", [0.5, 0.5])
        first_option = PoolOption("FirstPass", 0, "serve", serve_v1.id)
        add_skill_pool_version(session, run.id, [first_option])
        add_skill_pool_version(session, run.id, [first_option, PoolOption("FirstPass", 1, "serve", serve_v2.id)])
        running = enqueue(session, "matchup", {"a": hl0.id, "b": hl2.id, "episodes": 10, "seed": 0}, run_id=run.id)
        queued = enqueue(session, "train_best_response", {"population": stage2.id}, run_id=run.id)
        evaluation = NashEvaluation(
            run_id=run.id,
            policy_ids=[hl0.id, hl1.id],
            payoff=[[0.0, 0.45], [-0.45, 0.0]],
            weights=[1.0, 0.0],
            results={str(stage2.id): {"win_rate": 0.61}, str(fsp.id): {"win_rate": 0.52}},
        )
        session.add(evaluation)
        session.flush()
        ids = League(
            run.id,
            serve_v1.id,
            serve_v2.id,
            (hl0.id, hl1.id, hl2.id),
            stage2.id,
            fsp.id,
            running.id,
            queued.id,
            evaluation.id,
        )
    assert claim(engine, "worker-1", kinds=["matchup"]).id == ids.running_job
    heartbeat(engine, ids.running_job, "worker-1", progress=0.4)
    hl0_id, hl1_id, hl2_id = ids.hl
    for seed, (a, b, (w, d, l)) in enumerate(
        [(hl0_id, hl1_id, HL0_VS_HL1), (hl1_id, hl0_id, HL1_VS_HL0), (hl0_id, hl2_id, HL0_VS_HL2)]
    ):
        record_result(
            engine,
            Side(a),
            Side(b),
            seed=seed,
            wins=w,
            draws=d,
            losses=l,
            run_id=ids.run_id,
            job_id=ids.running_job,
            fault_counts={"b:ball_out": 1},
        )
    record_result(
        engine,
        Side(population_id=ids.fsp, weights=[0.5, 0.5]),
        Side(hl2_id),
        seed=9,
        wins=4,
        draws=0,
        losses=6,
        run_id=ids.run_id,
        key="fsp-vs-hl2",
    )
    return ids


def record_point(folder) -> tuple[bytes, dict]:
    """One real point recorded as MCAP into `folder` (hovering drones until the ball lands): its
    bytes and the recorder's metadata."""
    import numpy as np

    from sim.game import VolleyballGame
    from sim.spec import HOVER_ACTION
    from workers.replay import EpisodeRecorder

    game = VolleyballGame(1, seed=0, nthread=1)
    game.reset()
    recorder = EpisodeRecorder(game, folder, rate=1.0, metadata={"run": "hcsp-demo"})
    files = []
    while not files:
        files = recorder.step(game.step(np.full((1, 6, 4), HOVER_ACTION)))
    game.close()
    path, meta = files[0]
    return Path(path).read_bytes(), meta
