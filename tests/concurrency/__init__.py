"""Tests of many robots on one map: concurrent application through threads and through service replicas."""
