"""The co-simulation: one run of a scenario in SUMO with the egos on the HEV plant.

`run_cosim` (in `scenarios.cosim.loop`) is the entry; the step's pieces are the
`sensor` (every SUMO read), `leaders` (pure matching), `roads` (the grade under each
car), `control` (ACC law, V2V, PID/SMC, plant), `actuator` (every SUMO write),
`recorder` (buffers, energy, `RunData`) and `events` (cut-in, collisions); `setup`
and `routes` build a run, `sumo_io` is the connection.
"""
