# One primitive of a Lanelet2 map on a route: its id in the map and its kind ("lane", ...).
int64 id
string primitive_type
