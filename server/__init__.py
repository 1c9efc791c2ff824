"""The asyncio websocket service and the command line: the only layer with I/O."""
