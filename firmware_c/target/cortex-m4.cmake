# cortex-m4.cmake - CMake toolchain file: arm-none-eabi-gcc for a Cortex-M4F (hard float, FPv4-SP).
#   cmake -S build/firmware/int8 -B build/cm4 -DCMAKE_TOOLCHAIN_FILE=firmware_c/target/cortex-m4.cmake \
#         -DNAVPOLICY_FLOAT_API=OFF && cmake --build build/cm4        # -> build/cm4/libnavpolicy.a
# The flags are make target's for the M4F (host_sim/target.py CORES["m4f"]) plus the section flags its
# linker garbage-collects with. Only static libraries are tried (no startup code or linker script here).
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)
set(CMAKE_C_COMPILER arm-none-eabi-gcc)
set(CMAKE_AR arm-none-eabi-ar)
set(CMAKE_RANLIB arm-none-eabi-ranlib)
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)
set(CMAKE_C_FLAGS_INIT "-mthumb -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -ffunction-sections -fdata-sections")
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
