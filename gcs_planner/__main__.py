from gcs_planner.cli.main import run

run()
