"""Tests of the zenoh wire, the robot publisher, the planner client and the service's stream worker."""
