# One tracked object: an id stable across messages, how likely it exists (0 - 1), its class
# hypotheses, its motion and its shape.
unique_identifier_msgs/UUID object_id
float32 existence_probability
ObjectClassification[] classification
TrackedObjectKinematics kinematics
Shape shape
