"""The traversal-order planner: exact optimum, local search, GA, CSV input, the learned policy and ``multipick route``."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import torch

from multipick.planners.route.constructive import (
    PolicyConfig,
    load_policy,
    policy_tours,
    save_policy,
    symmetries,
    tour_lengths,
)
from multipick.planners.route.exact import ExactConfig, solve_exact
from multipick.planners.route.genetic import (
    GeneticConfig,
    genetic_algorithm,
    order_crossover,
)
from multipick.planners.route.instances import (
    distance_matrix,
    is_permutation,
    random_instances,
    random_picking_points,
    read_picking_points,
    route_from_tour,
    route_length,
    tour_length,
)
from multipick.planners.route.local_search import iterated_local_search, local_search
from multipick.planners.route.solver import PlannerConfig, nearest_neighbour, plan_route
from multipick.planners.route.training import TrainingConfig, train_policy
from runners.cli import main

TINY_POLICY = PolicyConfig(points=10, embedding_dim=16, heads=2, encoder_layers=1, feed_forward=32)


def brute_force(points: np.ndarray, open: bool) -> float:
    """The shortest closed tour (from point 0) or open path over all orders."""
    n = len(points)
    if open:
        return min(route_length(order, points, True) for order in itertools.permutations(range(n)))
    return min(route_length((0, *rest), points, False) for rest in itertools.permutations(range(1, n)))


# The exact solver against brute force


@pytest.mark.parametrize("open", [False, True])
@pytest.mark.parametrize("n, seed", [(3, 0), (5, 1), (6, 2), (7, 3), (8, 4), (8, 5)])
def test_exact_solver_equals_brute_force(n, seed, open):
    points = random_picking_points(n, seed)
    dist = distance_matrix(points, open)
    result = solve_exact(dist)
    assert result.proven and is_permutation(result.tour, len(dist))
    route = route_from_tour(result.tour, n, open)
    assert is_permutation(route, n)
    assert route_length(route, points, open) == pytest.approx(brute_force(points, open), rel=1e-9)
    assert result.length == pytest.approx(route_length(route, points, open), rel=1e-9)


def test_exact_solver_out_of_time_reports_best_known_not_proven():
    points = random_picking_points(30, 7)
    dist = distance_matrix(points)
    result = solve_exact(dist, ExactConfig(time_limit=1e-6, fallback_kicks=20, fallback_seconds=5.0))
    assert not result.proven and is_permutation(result.tour, 30)
    assert result.length == pytest.approx(tour_length(result.tour, dist))


def test_exact_solver_cuts_subtours_on_two_far_clusters():
    rng = np.random.default_rng(3)
    points = np.vstack((rng.uniform(0, 10, (6, 2)), rng.uniform(1000, 1010, (6, 2))))
    result = solve_exact(distance_matrix(points))
    assert result.proven and result.cuts >= 2 and result.history[0] >= 2 and result.history[-1] == 1


# Local search


@pytest.mark.parametrize("seed", range(5))
def test_local_search_never_lengthens_and_returns_a_permutation(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 40))
    dist = distance_matrix(rng.uniform(0, 100, (n, 2)), open=bool(seed % 2))
    start = rng.permutation(len(dist))
    tour = local_search(start, dist)
    assert is_permutation(tour, len(dist))
    assert tour_length(tour, dist) <= tour_length(start, dist) + 1e-9
    better, _ = iterated_local_search(tour, dist, kicks=20, seed=seed)
    assert is_permutation(better, len(dist)) and tour_length(better, dist) <= tour_length(tour, dist) + 1e-9


def test_local_search_untangles_a_crossing():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    dist = distance_matrix(square)
    crossed = np.array([0, 2, 1, 3])
    assert tour_length(local_search(crossed, dist), dist) == pytest.approx(4.0)


# The genetic algorithm


def test_order_crossover_gives_permutations_that_keep_a_slice_of_the_first_parent():
    rng = np.random.default_rng(0)
    first = np.argsort(rng.random((50, 12)), axis=1)
    second = np.argsort(rng.random((50, 12)), axis=1)
    children = order_crossover(first, second, np.random.default_rng(1))
    assert all(is_permutation(child, 12) for child in children)
    assert (children == first).sum(axis=1).min() >= 1


def test_genetic_algorithm_is_valid_deterministic_and_improves():
    dist = distance_matrix(random_picking_points(20, 11))
    config = GeneticConfig(generations=150, seed=4)
    tour, info = genetic_algorithm(dist, config)
    again, _ = genetic_algorithm(dist, config)
    other, _ = genetic_algorithm(dist, GeneticConfig(generations=150, seed=5))
    assert is_permutation(tour, 20) and np.array_equal(tour, again)
    assert not np.array_equal(tour, other)
    best = info["best_by_generation"]
    assert len(best) == 151 and all(b <= a + 1e-9 for a, b in zip(best, best[1:]))  # elitism
    assert best[-1] < 0.7 * best[0] and tour_length(tour, dist) == pytest.approx(best[-1])


# Instances and CSV files


def test_random_instances_do_not_depend_on_the_count():
    assert np.array_equal(random_instances(2, 9, 3)[1], random_instances(5, 9, 3)[1])
    points = random_instances(1, 9, 3, low=100, high=700)[0]
    assert points.min() >= 100 and points.max() <= 700


def test_csv_with_header_reads_back(tmp_path):
    path = tmp_path / "points.csv"
    path.write_text("x,y\n1,2\n\n3.5, 4\n-5,6e1\n")
    assert read_picking_points(path).tolist() == [[1.0, 2.0], [3.5, 4.0], [-5.0, 60.0]]


@pytest.mark.parametrize(
    "text, message",
    [
        ("x,y\n1,2\n3,4\noops,5\n", "line 4: 'oops,5' is not a point"),
        ("1,2\n3,4,5\n6,7\n", "line 2"),
        ("1,2\n3,nan\n6,7\n", "line 2"),
        ("1,2\n3,4\n", "2 picking points; allowed: at least 3"),
        ("", "0 picking points"),
    ],
)
def test_bad_csv_is_one_line_naming_file_and_line(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError) as error:
        read_picking_points(path)
    assert message in str(error.value) and "bad.csv" in str(error.value) and "\n" not in str(error.value)


# The learned policy


def test_training_changes_the_loss_and_the_checkpoint_round_trips(tmp_path):
    torch.set_num_threads(1)
    policy, info = train_policy(TINY_POLICY, TrainingConfig(steps=4, batch_size=4, validation_instances=2))
    assert info["steps"] == 4 and len(set(info["loss"])) > 1
    fresh = train_policy(TINY_POLICY, TrainingConfig(steps=1, batch_size=4, validation_instances=0))[0]
    assert any(not torch.equal(a, b) for a, b in zip(policy.parameters(), fresh.parameters()))
    path = save_policy(policy, tmp_path / "policy.pt", {"steps": info["steps"]})
    loaded, training = load_policy(path)
    assert training["steps"] == 4 and loaded.config == policy.config
    for points in random_instances(3, 10, 9):
        tours, again = policy_tours(policy, points, keep=4), policy_tours(loaded, points, keep=4)
        assert len(tours) == len(again) and all(np.array_equal(a, b) for a, b in zip(tours, again))
        assert all(is_permutation(tour, 10) for tour in tours)
    assert not list(tmp_path.glob("*.tmp"))


def test_symmetries_keep_every_length():
    coords = torch.rand(3, 7, 2)
    tours = torch.stack([torch.randperm(7) for _ in range(3)])[:, None]  # (3, 1, 7)
    lengths = tour_lengths(symmetries(coords), tours.repeat(8, 1, 1)).view(8, 3)
    assert torch.allclose(lengths, lengths[:1].expand(8, 3), atol=1e-5)


def test_planner_stages_never_lengthen_and_open_policy_gives_paths():
    torch.manual_seed(0)
    policy, _ = train_policy(
        PolicyConfig(points=10, open=True, embedding_dim=16, heads=2, encoder_layers=1, feed_forward=32),
        TrainingConfig(steps=1, batch_size=2, validation_instances=0),
    )
    points = random_picking_points(10, 2)
    tour, info = plan_route(policy, points, PlannerConfig(keep=3, kicks=10))
    assert is_permutation(tour, 11) and info["final_length"] <= info["refined_length"] + 1e-9
    assert info["refined_length"] <= info["policy_length"] + 1e-9
    optimum = solve_exact(distance_matrix(points, open=True)).length
    assert info["final_length"] >= optimum - 1e-9
    assert route_length(route_from_tour(tour, 10, True), points, True) == pytest.approx(info["final_length"])


def test_nearest_neighbour_visits_every_point_once():
    dist = distance_matrix(random_picking_points(15, 1))
    assert is_permutation(nearest_neighbour(dist, start=3), 15)


# The command


def test_route_command_runs_end_to_end(tmp_path, capsys):
    out, report = tmp_path / "route", tmp_path / "r.json"
    argv = ["route", "--instances", "2", "--points", "12", "--ga-generations", "20", "--train-minutes", "0.05",
            "--kicks", "10", "--out", str(out), "--threads", "1"]  # fmt: skip
    assert main([*argv, "--json", str(report)]) == 0
    text = capsys.readouterr().out
    assert "reference (integer program)" in text and "2/2" in text
    result = json.loads(report.read_text())
    assert result["instance_count"] == 2 and result["summary"]["reference"]["proven"] == 2
    assert result["summary"]["reference"]["mean_gap_pct"] == 0.0
    for method in ("genetic", "nearest", "policy", "refined", "ours"):
        assert result["summary"][method]["mean_gap_pct"] >= -1e-9
    assert (out / "route-instance-0.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "policy.pt").is_file()

    # The saved policy is reused, and gives the same tours
    again = tmp_path / "again.json"
    assert main([*argv, "--policy", str(out / "policy.pt"), "--json", str(again)]) == 0
    reused = json.loads(again.read_text())
    assert [r["policy_length"] for r in reused["instances_detail"]] == [
        r["policy_length"] for r in result["instances_detail"]
    ]


def test_route_command_on_a_csv_with_open_routes(tmp_path, capsys):
    path = tmp_path / "points.csv"
    path.write_text("x,y\n" + "\n".join(f"{x:.3f},{y:.3f}" for x, y in random_picking_points(8, 5)) + "\n")
    argv = ["route", "--csv", str(path), "--open", "--ga-generations", "10", "--train-minutes", "0.02",
            "--kicks", "5", "--out", str(tmp_path / "o"), "--threads", "1"]  # fmt: skip
    assert main(argv) == 0
    result = json.loads((tmp_path / "o" / "route.json").read_text())
    assert result["picking_points"] == 8 and result["settings"]["open"]
    optimum = brute_force(np.loadtxt(path, delimiter=",", skiprows=1), True)
    assert result["summary"]["reference"]["mean_length"] == pytest.approx(optimum)
    assert result["summary"]["ours"]["mean_length"] >= optimum - 1e-9


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--instances", "-1"], "--instances=-1 must be >= 1"),
        (["--points", "2"], "--points=2 must be >= 3"),
        (["--low", "700", "--high", "100"], "--low=700 and --high=100"),
        (["--csv", "no-such.csv"], "--csv='no-such.csv': no such file"),
        (["--csv", "."], "is a folder"),
        (["--speed", "0"], "--speed=0 must be > 0"),
        (["--pick-time", "-1"], "--pick-time=-1 must be >= 0"),
        (["--ga-generations", "-3"], "--ga-generations=-3"),
        (["--threads", "0"], "--threads=0"),
        (["--policy", "nowhere.pt"], "--policy='nowhere.pt': no such file"),
        (["--json", "."], "--json='.' is a folder"),
        (["--train-minutes", "0"], "--train-minutes=0 must be > 0"),
    ],
)
def test_bad_route_input_is_one_line_and_exit_status_2(capsys, argv, message):
    assert main(["route", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err


def test_route_command_rejects_a_bad_csv_file_and_a_folder_for_out(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2\n3,4\nx;y\n")
    assert main(["route", "--csv", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.csv line 3" in err
    assert main(["route", "--out", str(bad)]) == 2
    assert "--out=" in capsys.readouterr().err
