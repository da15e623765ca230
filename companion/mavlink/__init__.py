"""MAVLink adapter: pymavlink as a codec only, sockets owned by asyncio."""
