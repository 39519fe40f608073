# The Fast DDS peer of tests/test_bridge.py: C++ types generated from ros2_msgs.idl by
# fastddsgen at build time, linked against Debian's libfastrtps-dev (Fast DDS 2.x).
cmake_minimum_required(VERSION 3.16)
project(clustersync_fastdds_peer CXX)
set(CMAKE_CXX_STANDARD 14)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(fastcdr REQUIRED)
find_package(fastrtps REQUIRED)
find_program(FASTDDSGEN fastddsgen REQUIRED)

set(IDL ${CMAKE_CURRENT_SOURCE_DIR}/ros2_msgs.idl)
set(GEN ${CMAKE_CURRENT_BINARY_DIR}/generated)
set(GEN_SOURCES ${GEN}/ros2_msgs.cxx ${GEN}/ros2_msgsPubSubTypes.cxx)
add_custom_command(
  OUTPUT ${GEN_SOURCES} ${GEN}/ros2_msgs.h ${GEN}/ros2_msgsPubSubTypes.h
  COMMAND ${CMAKE_COMMAND} -E make_directory ${GEN}
  COMMAND ${FASTDDSGEN} -replace -d ${GEN} ${IDL}
  DEPENDS ${IDL}
  COMMENT "fastddsgen ros2_msgs.idl")

add_executable(fastdds_peer peer.cpp ${GEN_SOURCES})
target_include_directories(fastdds_peer PRIVATE ${GEN})
target_link_libraries(fastdds_peer fastrtps fastcdr)
