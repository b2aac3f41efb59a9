"""``multipick evaluate --report``: a Markdown report with its tables and plots, and one line on bad input."""

import json

from runners.cli import main


def test_report_of_a_planner_comparison_has_the_table_and_the_plot(tmp_path, capsys):
    ablation = tmp_path / "ablate.json"
    row = {"success_rate": 0.5, "collision_rate": 0.25, "timeout_rate": 0.25, "tool_path_m_success": 0.5,
           "joint_path_rad_success": 2.0, "training_seconds": 60.0, "training_iterations": 3}  # fmt: skip
    ablation.write_text(json.dumps({"episodes": 4, "seed": 7, "studies": {"obstacle-reward": {"apf": row}}}))
    folder = tmp_path / "report"
    pipeline = tmp_path / "pipeline.json"
    pipeline.write_text(json.dumps({"method": "rrt-connect", "task": "pick", "episodes": 2, "seed": 7, "success_rate": 1.0,
                                    "stages": {"rigid": 1, "flexible": 1, "shifted": 0, "failed": 0}}))  # fmt: skip
    argv = ["evaluate", "--planner", "rrt-connect,apf", "--episodes", "3", "--report", str(folder),
            "--report-ablation", str(ablation), "--report-pipeline", str(pipeline)]  # fmt: skip
    assert main(argv) == 0
    assert f"report: {folder / 'report.md'}" in capsys.readouterr().out
    text = (folder / "report.md").read_text()
    assert "| rrt-connect |" in text and "| apf |" in text and "methods.png" in text
    assert "The paper's pipeline (rrt-connect)" in text and "| flexible | 1 | 50.0% |" in text
    assert "### obstacle-reward" in text and "| apf | 50.0% | 25.0% |" in text
    assert (folder / "methods.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_of_the_pipeline_counts_the_stages(tmp_path):
    folder = tmp_path / "report"
    assert main(["evaluate", "--planner", "apf", "--pipeline", "--episodes", "3", "--report", str(folder)]) == 0
    text = (folder / "report.md").read_text()
    assert "The paper's pipeline (apf)" in text and "| rigid |" in text and "| failed |" in text


def test_bad_report_input_is_one_line(tmp_path, capsys):
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    cases = [
        (["evaluate", "--planner", "apf", "--episodes", "2", "--report", str(tmp_path / "r"), "--report-route", str(broken)],
         "--report-route"),
        (["evaluate", "--planner", "apf", "--report-ablation", str(broken)], "add --report"),
    ]  # fmt: skip
    for argv, message in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err


def test_report_includes_the_traversal_order_and_its_pictures(tmp_path):
    route_dir = tmp_path / "route"
    assert main(["route", "--instances", "2", "--points", "10", "--ga-generations", "10", "--train-minutes", "0.02",
                 "--kicks", "5", "--out", str(route_dir), "--json", str(route_dir / "route.json")]) == 0  # fmt: skip
    folder = tmp_path / "report"
    argv = ["evaluate", "--planner", "apf", "--episodes", "2", "--report", str(folder),
            "--report-route", str(route_dir / "route.json")]  # fmt: skip
    assert main(argv) == 0
    text = (folder / "report.md").read_text()
    assert "## Traversal order" in text and "| reference (integer program) |" in text and "proved 2 optima" in text
    assert (folder / "route-instance-0.png").is_file() and "route-instance-0.png" in text
