"""The fmpy-based co-simulation suite: the engine (`orchestrator.cosim`), the bridges to other
tools (`orchestrator.interop`) and, in the modules here, the application on top of both: the
`orchestrator` command, tuning and campaign drivers, their engines, the results store and the bench.
"""
