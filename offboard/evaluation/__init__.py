"""Evaluation: everything that flies the product to measure it, none of it in the flight path.

* `sim`: `offboard sim` (the daemon against the bundled SITL, in process or in lockstep).
* `report`, `plots`: the flight report (`report.json`) and its figures.
* `campaign`, `engines`, `tune`: seed campaigns on the local or the Ray engine, and the tuner.
* `suite`: `offboard bench --suite`, the side-by-side benchmark table.
* `latency`: the telemetry -> setpoint latency benchmark (`offboard run --bench`).
* `closed_loop`: the pure closed-loop study of the paper's rigid body under the dual-loop law.
"""
