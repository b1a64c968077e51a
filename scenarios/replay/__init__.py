"""Replays of measured platoons (the JRC's OpenACC database) in SUMO: reading and
checking the data files (`scenarios.replay.data`), the scenario built from a platoon
(`scenarios.replay.build`) and ``hev-acc replay`` (`scenarios.replay.run`)."""
