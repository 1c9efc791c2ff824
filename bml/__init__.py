"""BML 1.0 and the SmartBody dialect: parse, validate, schedule, build feedback.

Pure: no sockets, no asyncio, no clock; knows nothing of gaze/ internals.
"""
