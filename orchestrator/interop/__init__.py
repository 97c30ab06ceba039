"""Bridges to other FMI tools: the SSP export, the whole loop as one container FMU, and the
environment a C host needs to load pythonfmu FMUs. Built on the engine (`orchestrator.cosim`).
"""
