cmake_minimum_required(VERSION 3.8)
project(busdoor_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ModalEstimate.msg"
  "msg/Spectrum.msg"
  "msg/GapDiagnosis.msg"
  "msg/ModelInfo.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
