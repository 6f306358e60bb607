"""The live 3D view: the arm as Foxglove scenes over a WebSocket (foxglove-sdk)."""
