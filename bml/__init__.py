"""BML 1.0 and the SmartBody dialect: parse, validate, schedule, build feedback.

Pure: no sockets, no asyncio, no clock, no files but the NVBG rule stylesheets; knows
nothing of gaze/ internals.
"""
