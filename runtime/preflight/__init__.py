"""Preflight: is the boat ready for this runtime? ``usv-preflight`` and the checks ``usv-runtime``
runs before it takes the helm (docs/preflight.md).

Functional core, imperative shell:

==========================================  ====================================================
:mod:`runtime.preflight.facts`              the facts judged and the check lines (plain values)
:mod:`runtime.preflight.checks`             every check, a pure function of the facts; the
                                            parameters ``--fix`` recommends
:mod:`runtime.preflight.safety`             the checks of ArduRover's own failsafes, fence and
                                            the safety pilot's override switch
:mod:`runtime.preflight.mavsdk_client`      the vehicle through MAVSDK: connection strings,
                                            gathering, parameter writes
:mod:`runtime.preflight.onboard`            radar scans on Zenoh and the policy files as facts
:mod:`runtime.preflight.run`                one preflight: gather, check, fix and read back
:mod:`runtime.preflight.report`             the table and the JSON object
:mod:`runtime.preflight.cli`                ``usv-preflight``
:mod:`runtime.preflight.gate`               the checks before ``usv-runtime`` arms
==========================================  ====================================================
"""
