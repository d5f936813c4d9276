"""Design: turning a design problem into verified gains."""
