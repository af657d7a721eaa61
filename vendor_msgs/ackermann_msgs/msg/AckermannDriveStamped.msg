# An AckermannDrive command with a time stamp and frame.
std_msgs/Header header
AckermannDrive drive
