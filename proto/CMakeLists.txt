# Generated C++ for the rigloc.v1 API (protobuf messages + gRPC stubs).
set(RIGLOC_PROTO_OUT ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${RIGLOC_PROTO_OUT})
set(RIGLOC_PROTO_SRCS)
set(RIGLOC_REFLECTION_SRCS)
foreach(proto rigloc/v1/rigloc rigloc/v1/session_snapshot grpc/health/v1/health grpc/reflection/v1alpha/reflection)
  set(outputs ${RIGLOC_PROTO_OUT}/${proto}.pb.cc ${RIGLOC_PROTO_OUT}/${proto}.pb.h
              ${RIGLOC_PROTO_OUT}/${proto}.grpc.pb.cc ${RIGLOC_PROTO_OUT}/${proto}.grpc.pb.h)
  add_custom_command(
    OUTPUT ${outputs}
    COMMAND protobuf::protoc --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
            --cpp_out=${RIGLOC_PROTO_OUT} --grpc_out=${RIGLOC_PROTO_OUT}
            --plugin=protoc-gen-grpc=${RIGLOC_GRPC_CPP_PLUGIN}
            ${CMAKE_CURRENT_SOURCE_DIR}/${proto}.proto
    DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${proto}.proto
    COMMENT "Generating C++ for ${proto}.proto")
  if(proto MATCHES "reflection")
    list(APPEND RIGLOC_REFLECTION_SRCS ${outputs})
  else()
    list(APPEND RIGLOC_PROTO_SRCS ${outputs})
  endif()
endforeach()
add_library(rigloc_proto ${RIGLOC_PROTO_SRCS})
add_library(rigloc::proto ALIAS rigloc_proto)
target_include_directories(rigloc_proto PUBLIC ${RIGLOC_PROTO_OUT})
target_link_libraries(rigloc_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
target_compile_options(rigloc_proto PRIVATE -w)

# Reflection client stubs, for tests only (grpc++_reflection has its own copy for the server).
add_library(rigloc_reflection_proto ${RIGLOC_REFLECTION_SRCS})
target_include_directories(rigloc_reflection_proto PUBLIC ${RIGLOC_PROTO_OUT})
target_link_libraries(rigloc_reflection_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
target_compile_options(rigloc_reflection_proto PRIVATE -w)

# Conversions between the API messages and rigloc's types, with validation that names fields.
add_library(rigloc_api convert.cc)
add_library(rigloc::api ALIAS rigloc_api)
target_include_directories(rigloc_api PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rigloc_api PUBLIC rigloc::proto rigloc::io rigloc::pose)
# Its second part, the server's results (the localizer's and the fusion's types).
add_library(rigloc_api_service service_convert.cc)
add_library(rigloc::api_service ALIAS rigloc_api_service)
target_link_libraries(rigloc_api_service PUBLIC rigloc::api rigloc::localizer rigloc::fusion)
