from pcframework.train.select import Scored, best_of, halving_cost, halving_schedule, keep_best


def test_best_of_prefers_success_then_speed_then_id():
    scored = [
        Scored("c0", True, 0.5, 1000),
        Scored("c1", True, 0.9, 5000),
        Scored("c2", True, 0.9, 3000),
        Scored("c3", False, None),
    ]
    assert best_of(scored).id == "c2"
    assert [s.id for s in keep_best(scored, 3)] == ["c2", "c1", "c0"]


def test_failed_candidates_are_never_selected():
    assert best_of([Scored("c0", False, None), Scored("c1", False, 1.0)]) is None
    assert best_of([]) is None


def test_halving_schedule_four_candidates():
    rounds = halving_schedule(4, 1000)
    assert [(r.survivors, r.until_steps) for r in rounds] == [(4, 250), (2, 500), (1, 1000)]
    # 4*250 + 2*250 + 1*500 = 2000 env steps, half of best-of-4 at the full budget
    assert halving_cost(rounds) == 2000


def test_halving_schedule_odd_and_single():
    rounds = halving_schedule(3, 800)
    assert rounds[-1].survivors == 1 and rounds[-1].until_steps == 800
    assert [r.survivors for r in rounds] == [3, 2, 1]
    assert halving_schedule(1, 500)[0].until_steps == 500


def test_steps_to_success_ignores_one_lucky_early_episode():
    from pcframework.train.callbacks import steps_to_success

    curve = [
        {"env_steps": 4096, "episodes": 1, "success": 1.0},
        {"env_steps": 8192, "episodes": 19, "success": 0.95},
        {"env_steps": 12288, "episodes": 30, "success": 0.4},
        {"env_steps": 16384, "episodes": 45, "success": 0.6},
        {"env_steps": 20480, "episodes": 60, "success": 0.92},
    ]
    assert steps_to_success(curve, 0.5) == 16384
    assert steps_to_success(curve, 0.9) == 20480
    assert steps_to_success(curve, 0.99) is None
    assert steps_to_success(curve, 0.9, min_episodes=1) == 4096
