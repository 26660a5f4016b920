"""`navmem serve`: a trained navigator behind HTTP and WebSocket, for a robot or a simulator elsewhere.

protocol (the messages), frames (bounded picture decoding), engine (the agents, as the evaluation
builds them), episodes, batching (the model thread), metrics, service (what a request does), app
(FastAPI routes and the token/body guard), server (address rule, uvicorn, signals). FastAPI and
uvicorn are the optional extra `navmem[serve]`, imported only here.
"""
