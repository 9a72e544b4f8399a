"""Helpers shared by several test modules: the rig emulator as a child process and daq_node
on it, the ROS harness, the faulty-link proxy, a full disk and the emulated sweep records.

pytest.ini puts test/ on the import path, so every test module imports them as
``helpers.<module>``.
"""
