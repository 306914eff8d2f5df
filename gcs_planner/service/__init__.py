"""Service layer: plan -> verify -> encode -> check -> upload fence, rally, mission -> read back -> fly.

Public entry points (imported lazily by the CLI; import the modules directly to keep start-up light):
`service.upload.prepare_upload / targets_for / upload_fleet`, `service.fly.fly`, `service.flight.fly_fleet`,
`service.backend.Backend / NativeBackend`, `service.results` (VehicleTarget, UploadOptions, VehicleResult,
FleetResult), `service.upload_bench.run_upload_bench`.
"""
