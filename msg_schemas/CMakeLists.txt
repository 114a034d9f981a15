# chpo_msgs: ROS 2 interface package built into a pip wheel (pip name ros-chpo-msgs) by
# scikit-build-core from the ros-jazzy-* PyPI wheels; no ROS installation is needed.
cmake_minimum_required(VERSION 3.22)
project(chpo_msgs C CXX)

if(NOT CMAKE_CXX_STANDARD)
  set(CMAKE_CXX_STANDARD 17)
endif()
set(BUILD_TESTING OFF CACHE BOOL "No linters/tests for the generated interface code" FORCE)

# scikit-build-core passes Python_EXECUTABLE; use the same interpreter everywhere.
if(DEFINED Python_EXECUTABLE AND NOT DEFINED Python3_EXECUTABLE)
  set(Python3_EXECUTABLE "${Python_EXECUTABLE}")
endif()
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)

# The ros-jazzy-* wheels install CMake configs, libraries and the ament resource index
# under the prefix of the environment they are installed in (pip's isolated build env
# here, or the venv for --no-build-isolation). Locate that prefix from a Python module of
# the generator wheels and expose it to find_package() and to ament (AMENT_PREFIX_PATH).
execute_process(
  COMMAND "${Python3_EXECUTABLE}" -c
    "import pathlib, rosidl_parser; print(pathlib.Path(rosidl_parser.__file__).resolve().parents[4])"
  OUTPUT_VARIABLE ROS_WHEELS_PREFIX
  OUTPUT_STRIP_TRAILING_WHITESPACE
  RESULT_VARIABLE _prefix_result)
if(NOT _prefix_result EQUAL 0 OR NOT EXISTS "${ROS_WHEELS_PREFIX}/share/ament_cmake_core")
  message(FATAL_ERROR "Cannot locate the ros-jazzy-* wheels' prefix (got '${ROS_WHEELS_PREFIX}')")
endif()
message(STATUS "ROS wheels prefix: ${ROS_WHEELS_PREFIX}")
list(PREPEND CMAKE_PREFIX_PATH "${ROS_WHEELS_PREFIX}")
if(DEFINED ENV{AMENT_PREFIX_PATH} AND NOT "$ENV{AMENT_PREFIX_PATH}" STREQUAL "")
  set(ENV{AMENT_PREFIX_PATH} "${ROS_WHEELS_PREFIX}:$ENV{AMENT_PREFIX_PATH}")
else()
  set(ENV{AMENT_PREFIX_PATH} "${ROS_WHEELS_PREFIX}")
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TaskSpec.msg"
  "msg/Observation.msg"
  "msg/HybridAction.msg"
  "msg/Transition.msg"
  "msg/PolicyUpdate.msg"
  "srv/ResetTask.srv"
  DEPENDENCIES builtin_interfaces std_msgs
)

# The wheels' exported <pkg>__rosidl_generator_py targets carry the include directories of
# the machine that built them (/opt/python/cp311-cp311/...). Point them at this
# interpreter's Python and NumPy headers instead.
get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  if(_target MATCHES "__rosidl_generator_py$")
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(_dirs)
      set(_fixed "")
      foreach(_dir IN LISTS _dirs)
        if(NOT _dir MATCHES "^/opt/python/")
          list(APPEND _fixed "${_dir}")
        endif()
      endforeach()
      list(APPEND _fixed ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
      list(REMOVE_DUPLICATES _fixed)
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
    endif()
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
