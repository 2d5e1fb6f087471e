"""FastCarRacing against gymnasium's CarRacing-v3, side by side: the same frames byte for byte, rewards,
terminations and infos, under the scripted driver, a random policy and the rarely taken render paths."""

import math
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pygame
import pytest
from gymnasium.envs.box2d.car_racing import PLAYFIELD, WINDOW_H, WINDOW_W, CarRacing

from rtrrl.envs.carracing import make_carracing
from rtrrl.envs.drivers import AverageHumanDriver
from rtrrl.envs.fast_carracing import BAR_ROWS, FAST_CARRACING_ID, GRASS, FastCarRacing, screen_points

TRACKS = (0, 1, 2, 3, 4)


def make_pair(**kwargs):
    return gym.make("CarRacing-v3", **kwargs), gym.make(FAST_CARRACING_ID, **kwargs)


def assert_same(stock_out, fast_out, where):
    """Equal outputs of reset (obs, info) or step (obs, reward, terminated, truncated, info)."""
    (stock_obs, *stock_rest), (fast_obs, *fast_rest) = stock_out, fast_out
    assert fast_obs.dtype == np.uint8 and np.array_equal(stock_obs, fast_obs), f"frames differ at {where}"
    assert stock_rest == fast_rest, f"reward/terminated/truncated/info differ at {where}"


def drive_side_by_side(stock, fast, seed, steps, policy):
    """Steps both with `policy(stock)` until either ends; returns the number of steps."""
    assert_same(stock.reset(seed=seed), fast.reset(seed=seed), (seed, "reset"))
    for t in range(steps):
        action = policy(stock)
        stock_out, fast_out = stock.step(action), fast.step(action)
        assert_same(stock_out, fast_out, (seed, t))
        if stock_out[2] or stock_out[3]:
            return t + 1
    return steps


@pytest.mark.slow
def test_frames_rewards_and_infos_match_the_stock_env_under_the_scripted_driver():
    stock, fast = make_pair()
    for seed in TRACKS:  # the driver reads the track on its first call
        assert drive_side_by_side(stock, fast, seed, 1000, AverageHumanDriver(seed=seed)) == 1000


@pytest.mark.slow
def test_frames_rewards_and_infos_match_the_stock_env_under_a_random_policy():
    stock, fast = make_pair()
    for seed in TRACKS:
        stock.action_space.seed(seed)
        drive_side_by_side(stock, fast, seed, 200, lambda env: env.action_space.sample())


def test_domain_randomised_colours_and_discrete_actions_match():
    for kwargs in [{"domain_randomize": True}, {"continuous": False}]:
        stock, fast = make_pair(**kwargs)
        stock.action_space.seed(7)
        drive_side_by_side(stock, fast, 7, 100, lambda env: env.action_space.sample())


def test_the_playfield_edge_and_tall_indicators_match():
    """Near the playfield's corner the background no longer covers the window (the stock polygon is drawn);
    spinning wheels push the ABS indicators above the bar (a taller strip is rebuilt)."""
    stock, fast = make_pair()
    assert_same(stock.reset(seed=0), fast.reset(seed=0), "reset")
    for env in (stock, fast):
        car = env.unwrapped.car
        dx, dy = PLAYFIELD - 30 - car.hull.position[0], PLAYFIELD - 30 - car.hull.position[1]
        for body in [car.hull, *car.wheels]:
            body.position = (body.position[0] + dx, body.position[1] + dy)
        for wheel in car.wheels:
            wheel.omega = 1500.0
    for t in range(200):
        stock_out, fast_out = stock.step(np.array([0.3, 1.0, 0.0])), fast.step(np.array([0.3, 1.0, 0.0]))
        assert_same(stock_out, fast_out, t)
        if t == 0:  # black beyond the playfield, above the (black) indicator bar
            assert (fast_out[0][:80] == 0).all(axis=-1).any(), "the playfield's corner should be in view"
        if stock_out[2]:
            break
    assert stock_out[4] == {"lap_finished": False}  # left the playfield


def test_rgb_array_renders_match():
    stock, fast = make_pair(render_mode="rgb_array")
    stock.reset(seed=5), fast.reset(seed=5)
    for t in range(60):  # the zoom-in and after
        stock.step(np.array([0.0, 0.5, 0.0])), fast.step(np.array([0.0, 0.5, 0.0]))
        if t % 10 == 0:
            assert np.array_equal(stock.render(), fast.render()), t


def test_vertices_move_bit_for_bit_as_pygame_moves_them_one_by_one():
    """`screen_points` against Vector2.rotate_rad, zoom, translate, with pygame's exact quarter turns."""
    rng = np.random.default_rng(0)
    polys = GRASS[:, :, ::8]
    angles = [*rng.uniform(-20, 20, 40), 0.0, math.pi / 2, -math.pi / 2, math.pi, 3 * math.pi / 2, 4 * math.pi, 5e-7]
    for angle in angles:
        zoom, translation = rng.uniform(0.5, 20), tuple(rng.uniform(-5000, 5000, 2))
        x, y = screen_points(polys, zoom, translation, angle)
        for vertex, polygon in np.ndindex(x.shape):
            moved = pygame.math.Vector2(tuple(polys[:, vertex, polygon])).rotate_rad(angle)
            assert (x[vertex, polygon], y[vertex, polygon]) == (moved[0] * zoom + translation[0],
                                                                moved[1] * zoom + translation[1]), angle


def test_the_indicator_bar_covers_exactly_the_rows_fast_carracing_leaves_undrawn():
    """BAR_ROWS: the stock bar polygon paints window rows [H − BAR_ROWS, H) edge to edge, and no other row."""
    surface = pygame.Surface((WINDOW_W, WINDOW_H))
    surface.fill((255, 255, 255))
    h = WINDOW_H / 40.0
    pygame.draw.polygon(surface, (0, 0, 0), [(WINDOW_W, WINDOW_H), (WINDOW_W, WINDOW_H - 5 * h),
                                             (0, WINDOW_H - 5 * h), (0, WINDOW_H)])
    black = (pygame.surfarray.array3d(surface) == 0).all(axis=-1)  # (W, H)
    assert black[:, WINDOW_H - BAR_ROWS:].all() and not black[:, :WINDOW_H - BAR_ROWS].any()


def test_make_carracing_builds_the_chosen_renderer_and_rejects_others():
    assert type(make_carracing().unwrapped) is FastCarRacing
    assert type(make_carracing(renderer="stock").unwrapped) is CarRacing
    fast = gym.make(FAST_CARRACING_ID)
    assert str(fast) == "<TimeLimit<OrderEnforcing<PassiveEnvChecker<FastCarRacing<rtrrl/FastCarRacing-v3>>>>>"
    assert fast.spec.max_episode_steps == gym.spec("CarRacing-v3").max_episode_steps
    with pytest.raises(ValueError, match="renderer"):
        make_carracing(renderer="bogus")


def test_every_command_that_makes_a_carracing_takes_the_renderer_from_params_or_its_flag():
    """`env.renderer` in params.yaml reaches the task's environments; --renderer sets it; fast is the default."""

    from experiments import demos, evaluate, finetune, pretrain
    from rtrrl.config import Params
    from rtrrl.tasks import TASKS

    p = Params()
    stock = replace(p, env=replace(p.env, renderer="stock"))
    assert type(TASKS["carracing"].make_env(p).unwrapped) is FastCarRacing
    assert type(TASKS["carracing"].make_env(stock).unwrapped) is CarRacing
    assert type(TASKS["carracing"].selection(stock)[0].unwrapped) is CarRacing
    for command, argv in ((demos, ["--out", "x"]), (pretrain, ["--demos", "d", "--out", "m", "--cell", "lru"]),
                          (evaluate, ["--checkpoint", "m", "--out", "e"]),
                          (finetune, ["--checkpoint", "m", "--out", "r"])):
        assert command.parse_args(argv).params.env.renderer == "fast"
        assert command.parse_args(argv + ["--renderer", "stock"]).params == stock
