"""What runs the graphs: the ``Engine`` interface, onnxruntime's and OpenVINO's engines, the
factory that picks one for a precision, and what they share (the manifest's state wiring, the
int8 variants, the precisions, thread counts and the CPU's flags).

The tracker imports ``protocol.Engine``, ``factory.make_engine`` and ``state_wiring``; nothing
here imports the tracker or its aids.
"""
