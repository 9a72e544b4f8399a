cmake_minimum_required(VERSION 3.16)
project(psr_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(service_msgs REQUIRED)
find_package(action_msgs REQUIRED)

# ROS 2 installed from PyPI wheels: the wheels' exported CMake targets carry the Python
# include directory of the machine that built them, which does not exist here. Replace such
# dangling entries with this interpreter's include directories. On a regular ROS 2 install
# no entry dangles and this block changes nothing.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
get_property(imported_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(imported_target IN LISTS imported_targets)
  get_target_property(include_dirs ${imported_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT include_dirs)
    continue()
  endif()
  set(fixed_dirs "")
  set(changed FALSE)
  foreach(include_dir IN LISTS include_dirs)
    if(include_dir MATCHES "(/include/python3|/numpy/)" AND NOT EXISTS "${include_dir}")
      list(APPEND fixed_dirs ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
      set(changed TRUE)
    else()
      list(APPEND fixed_dirs "${include_dir}")
    endif()
  endforeach()
  list(REMOVE_DUPLICATES fixed_dirs)
  if(changed)
    set_target_properties(${imported_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${fixed_dirs}")
  endif()
endforeach()

set(interface_files
  "msg/RigSample.msg"
  "msg/TailplaneCommand.msg"
  "msg/ModelEstimate.msg"
  "msg/BifurcationPoint.msg"
  "msg/SweepStatus.msg"
  "msg/CbcPoint.msg"
  "srv/StartSweep.srv"
  "srv/FitDerivatives.srv"
  "srv/BuildLimitCycleModel.srv"
  "action/RunSweep.action"
  "action/Identify.action"
  "action/BuildModel.action"
  "action/RunCbc.action"
)

rosidl_generate_interfaces(${PROJECT_NAME}
  ${interface_files}
  DEPENDENCIES std_msgs builtin_interfaces action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
