"""Tests build many runs from (track, vehicle, settlement) and keyword settings that mix the
scenario's fields (speed, x0, contact, ...) with run settings (duration, dt, modes, ...)."""

import dataclasses

import jaxtrack as jt

SCENARIO_FIELDS = {f.name for f in dataclasses.fields(jt.Scenario)}


def run(track, vehicle=None, settlement=None, *, perfect_contact=False, **kw):
    """``jt.simulate`` of the scenario these arguments describe."""
    fields = {k: v for k, v in kw.items() if k in SCENARIO_FIELDS}
    settings = {k: v for k, v in kw.items() if k not in SCENARIO_FIELDS}
    scenario = jt.Scenario(track, jt.Vehicle() if vehicle is None else vehicle,
                           jt.UniformSettlement(0.0) if settlement is None else settlement,
                           **fields)
    if perfect_contact:
        scenario = scenario.perfect_contact()
    return jt.simulate(scenario, **settings)
