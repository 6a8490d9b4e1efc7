# Host build of the firmware sources against the register stand-in (FW_HOST):
# cmocka unit tests (CTest), libFuzzer harnesses (clang only), the board simulator.
#   cmake -S firmware -B firmware/build/host -DCMAKE_C_COMPILER=clang -DFIRMWARE_SANITIZE=ON
#   cmake --build firmware/build/host -j2 && ctest --test-dir firmware/build/host --output-on-failure
cmake_minimum_required(VERSION 3.16)
project(sonar_board_host C)

set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
option(FIRMWARE_SANITIZE "Build tests with AddressSanitizer + UBSan" OFF)
option(FIRMWARE_FUZZ "Build the libFuzzer harnesses (needs clang)" ON)

find_package(Python3 REQUIRED COMPONENTS Interpreter)
find_library(CMOCKA_LIB cmocka REQUIRED)
find_path(CMOCKA_INCLUDE cmocka.h REQUIRED)

set(WARN -Wall -Wextra -Werror -Wshadow -Wstrict-prototypes)
set(SAN "")
if(FIRMWARE_SANITIZE)
  set(SAN -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
endif()

set(MODEL_SRC
  src/model/ring_buffer.c src/model/ez0.c src/model/sonar_filter.c src/model/packet.c
  src/model/nmea.c src/model/gps_local.c src/model/accel.c src/model/sequencer.c)
set(BOARD_SRC src/conductor/board_conductor.c src/conductor/board_config.c)
set(HW_SRC
  src/hardware/adc_hardware.c src/hardware/gpio_hardware.c src/hardware/uart_hardware.c
  src/hardware/timer_hardware.c src/hardware/system_hardware.c src/hardware/board_ports_lpc.c
  src/host/lpc214x_standin.c)

function(fw_lib name)
  add_library(${name} STATIC ${ARGN})
  target_include_directories(${name} PUBLIC include)
  # UART_TX_BURST=1: one byte per THRE service on the host, so a test sees every byte in U0THR
  target_compile_definitions(${name} PUBLIC FW_HOST UART_TX_BURST=1u)
  target_compile_options(${name} PRIVATE ${WARN} ${SAN})
  target_link_options(${name} PUBLIC ${SAN})
endfunction()
fw_lib(fw_model ${MODEL_SRC})
fw_lib(fw_board ${BOARD_SRC} ${HW_SRC})
target_link_libraries(fw_board PUBLIC fw_model)

set(VECTORS_JSON ${CMAKE_CURRENT_SOURCE_DIR}/../spec/packet_vectors.json)
set(VECTORS_H ${CMAKE_CURRENT_BINARY_DIR}/generated/packet_vectors.h)
add_custom_command(OUTPUT ${VECTORS_H}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_CURRENT_BINARY_DIR}/generated
  COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/tools/vectors_to_c.py ${VECTORS_JSON} ${VECTORS_H}
  DEPENDS ${VECTORS_JSON} tools/vectors_to_c.py VERBATIM)
add_custom_target(packet_vectors DEPENDS ${VECTORS_H})

enable_testing()
foreach(t test_model test_packet test_nmea test_registers test_sequencing)
  add_executable(${t} test/${t}.c)
  add_dependencies(${t} packet_vectors)
  target_include_directories(${t} PRIVATE ${CMOCKA_INCLUDE} ${CMAKE_CURRENT_BINARY_DIR}/generated)
  target_compile_options(${t} PRIVATE ${WARN} ${SAN})
  target_link_libraries(${t} PRIVATE fw_board ${CMOCKA_LIB} m)
  add_test(NAME ${t} COMMAND ${t})
  set_tests_properties(${t} PROPERTIES TIMEOUT 60)
endforeach()

add_executable(board_sim tools/board_sim.c)
target_compile_options(board_sim PRIVATE ${WARN})
target_compile_definitions(board_sim PRIVATE _XOPEN_SOURCE=700 _DEFAULT_SOURCE)
target_link_libraries(board_sim PRIVATE fw_board m)

if(FIRMWARE_FUZZ AND CMAKE_C_COMPILER_ID MATCHES "Clang")
  foreach(f fuzz_nmea fuzz_packet)
    add_executable(${f} fuzz/${f}.c ${MODEL_SRC})
    target_include_directories(${f} PRIVATE include)
    target_compile_definitions(${f} PRIVATE FW_HOST)
    target_compile_options(${f} PRIVATE ${WARN} -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all)
    target_link_options(${f} PRIVATE -fsanitize=fuzzer,address,undefined)
  endforeach()
endif()
