"""The 9-D game's refinements of the training profiles."""

from neural.training.profiles import PROFILES, SYSTEM_PROFILES, resolve


def test_paper_is_the_papers_schedule_for_the_9d_game():
    cfg = resolve("paper", system="collision9d")
    # "3 x 512" in DeepReach's count: four sine layers of 512
    assert (cfg.width, cfg.depth, cfg.points) == (512, 4, 65000)
    assert (cfg.pretrain_steps, cfg.steps, cfg.total_steps) == (60000, 100000, 160000)
    # the refinement leaves the other systems' paper profile alone
    assert resolve("paper", system="air3d").pretrain_steps == PROFILES["paper"].pretrain_steps


def test_refinements_name_real_fields_and_overrides_still_win():
    for (profile, system), settings in SYSTEM_PROFILES.items():
        if system != "collision9d":
            continue
        cfg = resolve(profile, system=system)
        for key, value in settings.items():
            assert getattr(cfg, key) == value
    assert resolve("paper", {"steps": "5"}, system="collision9d").steps == 5


def test_the_default_reference_is_the_pairwise_bound_a_warm_start_needs():
    from reachbench.core.systems import make_system
    from reachbench.harness.references import plan

    # quick as it is (measured better than its warm-started variant so far)
    assert resolve("quick", system="collision9d") == PROFILES["quick"]
    assert plan(make_system("collision9d"), ("neural",), None).name == "pairwise"
