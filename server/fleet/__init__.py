"""The master control side of VDA 5050: route graph, traffic control, order dispatch, fleet jobs."""
