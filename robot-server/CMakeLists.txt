cmake_minimum_required(VERSION 3.16)
project(robot_server CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
add_compile_options(-Wall -Wextra -Wpedantic)

find_package(Threads REQUIRED)
# JSON of the network protocol: nlohmann/json, header-only (Debian nlohmann-json3-dev).
find_package(nlohmann_json 3.9 REQUIRED)

add_library(robot_core STATIC
  src/sim_plant.cpp
  src/odometry.cpp
  src/pi_controller.cpp
  src/trajectory.cpp
  src/smc.cpp
  src/ekf_bank.cpp
  src/controller.cpp
  src/sim_runner.cpp
  src/rt_loop.cpp
  src/sonar_packet.cpp
  src/serial_sonar.cpp
  src/json.cpp
  src/mcap_writer.cpp
  src/recorder.cpp
  src/sonar_ring.cpp
  src/robot_service.cpp
  src/server.cpp
  src/app.cpp)
target_include_directories(robot_core PUBLIC include)
target_link_libraries(robot_core PUBLIC Threads::Threads util nlohmann_json::nlohmann_json)

# ComediHal is built whenever comedilib is installed (Debian libcomedi-dev), card or not.
find_path(COMEDI_INCLUDE_DIR comedilib.h)
find_library(COMEDI_LIBRARY comedi)
if(COMEDI_INCLUDE_DIR AND COMEDI_LIBRARY)
  message(STATUS "comedilib found: ${COMEDI_LIBRARY} (building ComediHal)")
  target_sources(robot_core PRIVATE src/comedi_hal.cpp)
  target_include_directories(robot_core PRIVATE ${COMEDI_INCLUDE_DIR})
  target_link_libraries(robot_core PUBLIC ${COMEDI_LIBRARY})
  target_compile_definitions(robot_core PUBLIC ROBOT_HAVE_COMEDI=1)
else()
  message(WARNING "comedilib not found: ComediHal not built (install libcomedi-dev)")
endif()

add_executable(robot-server src/main.cpp)
target_link_libraries(robot-server PRIVATE robot_core)

add_executable(loop_jitter_bench bench/loop_jitter_bench.cpp)
target_link_libraries(loop_jitter_bench PRIVATE robot_core)

enable_testing()
find_package(GTest REQUIRED)
include(GoogleTest)
set(ROBOT_TESTS test_odometry test_pi test_trajectory test_smc test_ekf_bank test_controller
    test_hal test_app test_sonar_packet test_recorder test_recorder_kill test_server)
foreach(t ${ROBOT_TESTS})
  add_executable(${t} tests/${t}.cpp)
  target_link_libraries(${t} PRIVATE robot_core GTest::gtest_main)
  if(t STREQUAL "test_server")
    gtest_discover_tests(${t} DISCOVERY_TIMEOUT 30 PROPERTIES RUN_SERIAL TRUE)
  else()
    gtest_discover_tests(${t} DISCOVERY_TIMEOUT 30)
  endif()
endforeach()
# test_server (above) runs serially: it measures the loop period under 50 monitors.
# The shared packet vectors of the firmware spec (spec/packet_vectors.json).
target_compile_definitions(test_sonar_packet PRIVATE
  PACKET_VECTORS_JSON="${CMAKE_CURRENT_SOURCE_DIR}/../spec/packet_vectors.json")
# Separate binary: it replaces global operator new to count allocations inside step().
add_executable(test_no_alloc tests/test_no_alloc.cpp)
target_link_libraries(test_no_alloc PRIVATE robot_core GTest::gtest)
gtest_discover_tests(test_no_alloc DISCOVERY_TIMEOUT 30)

# libFuzzer harness over the frame decoder and every message handler (clang only, ASan + UBSan):
#   cmake -S robot-server -B robot-server/build/fuzz -G Ninja -DCMAKE_CXX_COMPILER=clang++ -DROBOT_FUZZ=ON
#   cmake --build robot-server/build/fuzz -j2 --target fuzz_server
# (test.sh builds it and runs it for a fixed number of inputs.)
option(ROBOT_FUZZ "Build the libFuzzer harness (needs clang)" OFF)
if(ROBOT_FUZZ AND CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  set(ROBOT_SAN -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
  get_target_property(ROBOT_CORE_SOURCES robot_core SOURCES)
  add_library(robot_core_fuzz STATIC ${ROBOT_CORE_SOURCES})
  target_include_directories(robot_core_fuzz PUBLIC include)
  target_link_libraries(robot_core_fuzz PUBLIC Threads::Threads util nlohmann_json::nlohmann_json)
  if(COMEDI_INCLUDE_DIR AND COMEDI_LIBRARY)
    target_include_directories(robot_core_fuzz PRIVATE ${COMEDI_INCLUDE_DIR})
    target_link_libraries(robot_core_fuzz PUBLIC ${COMEDI_LIBRARY})
    target_compile_definitions(robot_core_fuzz PUBLIC ROBOT_HAVE_COMEDI=1)
  endif()
  target_compile_options(robot_core_fuzz PRIVATE -g -O1 ${ROBOT_SAN} -fsanitize=fuzzer-no-link)
  add_executable(fuzz_server fuzz/fuzz_server.cpp)
  target_link_libraries(fuzz_server PRIVATE robot_core_fuzz)
  target_compile_options(fuzz_server PRIVATE -g -O1 ${ROBOT_SAN} -fsanitize=fuzzer)
  target_link_options(fuzz_server PRIVATE ${ROBOT_SAN} -fsanitize=fuzzer)
endif()
