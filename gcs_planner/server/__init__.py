"""The planner as a service: a JSON API and a web console over the plan -> verify -> upload -> fly pipeline.

`gcs-planner serve` runs `create_app` on uvicorn. Plans live in a store on disk (one plan directory per plan id,
the id a hash of the scenario), so a restart loses nothing and an identical scenario is answered from the store.
Planning runs in a worker process, uploads and flights on worker threads; a flight's fleet state streams to the
console as server-sent events. See docs/console.md.
"""

from gcs_planner.server.app import ServerConfig, create_app

__all__ = ["ServerConfig", "create_app"]
