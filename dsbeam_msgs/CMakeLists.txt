cmake_minimum_required(VERSION 3.8)
project(dsbeam_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ArmConfiguration.msg"
  "msg/ArmState.msg"
  "msg/DriveEmergency.msg"
  "msg/DriveStatus.msg"
  "msg/ErrorCode.msg"
  "msg/RackCommand.msg"
  "msg/TaskGoal.msg"
  "msg/TipTarget.msg"
  "msg/TrajectoryWaypoint.msg"
  "srv/Command.srv"
  "srv/ForwardKinematics.srv"
  "srv/InjectFault.srv"
  "srv/InverseKinematics.srv"
  "srv/LoadScene.srv"
  "srv/MoveTo.srv"
  "action/FollowTaskTrajectory.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
